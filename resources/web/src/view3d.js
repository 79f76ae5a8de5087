// The 3D view of the pages: the sparse cloud, each device's cameras as frustums in its
// colour (the desktop's palette), highlighted frames, a dense cloud and a deviation map
// (M3C2 distances from a survey) when there are.
import * as THREE from 'three';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
import { PLYLoader } from 'three/examples/jsm/loaders/PLYLoader.js';
import { cameraToWorld, rotationOf } from './model.js';

// The desktop's colours (ui/palette.cc): one per device; yellow is kept for shared points.
const PALETTE = [0x1f77b4, 0x2ca02c, 0xd62728, 0x9467bd, 0x17becf, 0xe377c2, 0xff7f0e, 0x8c564b,
  0x7f7f7f, 0xbcbd22];
const SHARED = [255, 221, 0];
const linear = (c) => (c <= 0.04045 ? c / 12.92 : ((c + 0.055) / 1.055) ** 2.4); // sRGB to linear.
export const deviceColor = (device) => PALETTE[Math.abs(Number(device) - 1) % PALETTE.length];

// The desktop's deviation colours (ui/deviation_pane.cc): Moreland's cool-warm map centred on
// 0, dark grey where M3C2 gave no distance, light grey for changes below the level of
// detection when only significant ones are shown.
const NO_DISTANCE = [70, 70, 70];
const INSIGNIFICANT = [175, 175, 175];
export function coolWarm(t) {
  const f = Math.min(1, Math.abs(t));
  const end = t < 0 ? [59, 76, 192] : [180, 4, 38];
  return [242, 242, 242].map((white, k) => Math.round(white * (1 - f) + end[k] * f));
}

// The 98th percentile of |distance| over the valid values (the desktop's default range).
export function deviationRange(distances) {
  const values = distances.filter((d) => d !== null && Number.isFinite(d)).map(Math.abs).sort((a, b) => a - b);
  if (!values.length) return 0;
  return values[Math.min(values.length - 1, Math.floor(0.98 * values.length))];
}

export class ModelView {
  constructor(canvas) {
    this.canvas = canvas;
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0x20242a);
    this.camera = new THREE.PerspectiveCamera(50, 1, 0.001, 1e6);
    this.camera.up.set(0, -1, 0); // COLMAP's world: y points down in the first camera.
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.addEventListener('change', () => this.render());
    this.sparse = null;
    this.frustums = null;
    this.dense = null;
    this.deviation = null;
    this.fitted = false;
    this.highlightShared = true;
    this.counts = { cameras: 0, points: 0, dense: 0, deviation: 0 };
    new ResizeObserver(() => this.resize()).observe(canvas);
    this.resize();
  }

  resize() {
    const width = this.canvas.clientWidth || 300;
    const height = this.canvas.clientHeight || 200;
    this.renderer.setSize(width, height, false);
    this.camera.aspect = width / height;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() {
    this.renderer.render(this.scene, this.camera);
  }

  // `highlight`: image ids drawn white and thicker (this phone's last frames).
  setModel(model, highlight = new Set()) {
    const points = [...model.points.values()];
    const positions = new Float32Array(points.length * 3);
    const colors = new Float32Array(points.length * 3);
    points.forEach((p, i) => {
      positions.set(p.xyz, 3 * i);
      // Points several devices see are highlighted, as on the desktop. Colours are sRGB
      // bytes; three.js works in linear light and encodes to sRGB when it draws.
      const rgb = p.devices > 1 && this.highlightShared ? SHARED : p.rgb;
      colors.set([linear(rgb[0] / 255), linear(rgb[1] / 255), linear(rgb[2] / 255)], 3 * i);
    });
    this.replace('sparse', positions, colors, 2.5);

    const cameras = [...model.cameras.values()];
    const centres = cameras.map((c) => cameraToWorld(rotationOf(c.qvec), c.tvec, [0, 0, 0]));
    const size = this.sceneSize(positions, centres);
    const lines = [];
    const lineColors = [];
    for (const c of cameras) {
      const R = rotationOf(c.qvec);
      const w = c.camera.width;
      const h = c.camera.height;
      const f = c.camera.params[0];
      const s = size * 0.04;
      const corner = (u, v) => cameraToWorld(R, c.tvec, [((u - w / 2) / f) * s, ((v - h / 2) / f) * s, s]);
      const o = cameraToWorld(R, c.tvec, [0, 0, 0]);
      const k = [corner(0, 0), corner(w, 0), corner(w, h), corner(0, h)];
      const segments = [[o, k[0]], [o, k[1]], [o, k[2]], [o, k[3]], [k[0], k[1]], [k[1], k[2]], [k[2], k[3]], [k[3], k[0]]];
      const color = new THREE.Color(highlight.has(c.image) ? 0xffffff : deviceColor(c.device));
      for (const [a, b] of segments) {
        lines.push(...a, ...b);
        lineColors.push(color.r, color.g, color.b, color.r, color.g, color.b);
      }
    }
    if (this.frustums) this.scene.remove(this.frustums);
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.Float32BufferAttribute(lines, 3));
    geometry.setAttribute('color', new THREE.Float32BufferAttribute(lineColors, 3));
    this.frustums = new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ vertexColors: true }));
    this.scene.add(this.frustums);
    this.counts.cameras = cameras.length;
    this.counts.points = points.length;
    if (!this.fitted && (points.length || cameras.length)) this.fit(positions, centres);
    this.render();
  }

  replace(name, positions, colors, pointSize) {
    if (this[name]) {
      this.scene.remove(this[name]);
      this[name].geometry.dispose(); // GPU buffers are not collected with the object.
      this[name].material.dispose();
    }
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.BufferAttribute(positions, 3));
    geometry.setAttribute('color', new THREE.BufferAttribute(colors, 3));
    const material = new THREE.PointsMaterial({ size: pointSize, sizeAttenuation: false, vertexColors: true });
    this[name] = new THREE.Points(geometry, material);
    this.scene.add(this[name]);
  }

  // A robust size of the scene: the spread of camera centres, or of the points.
  sceneSize(positions, centres) {
    const values = centres.length >= 2 ? centres.flat() : Array.from(positions);
    if (values.length < 6) return 1;
    const spread = [0, 1, 2].map((axis) => {
      const v = values.filter((_, i) => i % 3 === axis).sort((a, b) => a - b);
      return v[Math.floor(v.length * 0.9)] - v[Math.floor(v.length * 0.1)];
    });
    return Math.max(...spread, 1e-6);
  }

  // Looks at the middle of the points from beyond the middle of the cameras.
  fit(positions, centres) {
    const median = (values) => [0, 1, 2].map((axis) => {
      const v = values.filter((_, i) => i % 3 === axis).sort((a, b) => a - b);
      return v[Math.floor(v.length / 2)];
    });
    const size = this.sceneSize(positions, centres);
    const target = positions.length >= 3 ? median(Array.from(positions)) : median(centres.flat());
    let eye = centres.length ? median(centres.flat()) : [target[0], target[1], target[2] - size];
    let away = eye.map((e, i) => e - target[i]);
    const length = Math.hypot(...away);
    if (length < size * 0.1) away = [0, -0.6 * size, -size];
    else away = away.map((a) => (a / length) * Math.max(length * 1.8, size));
    eye = target.map((t, i) => t + away[i] - (i === 1 ? size * 0.5 : 0)); // A little from above.
    this.controls.target.set(...target);
    this.camera.position.set(...eye);
    this.camera.near = size / 1000;
    this.camera.far = size * 1000;
    this.camera.updateProjectionMatrix();
    this.controls.update();
    this.fitted = true;
  }

  // `map`: GET /jobs/{id}/inspection/map (points in the model's frame, distances, flags).
  showDeviation(map, { significantOnly = false, range = deviationRange(map.distance) } = {}) {
    const n = map.distance.length;
    const positions = new Float32Array(map.points);
    const colors = new Float32Array(3 * n);
    const tally = { valid: 0, significant: 0, positive: 0, negative: 0 };
    for (let i = 0; i < n; ++i) {
      const d = map.distance[i];
      let rgb = NO_DISTANCE;
      if (d !== null && Number.isFinite(d)) {
        tally.valid += 1;
        tally.significant += map.significant[i] ? 1 : 0;
        if (significantOnly && !map.significant[i]) rgb = INSIGNIFICANT;
        else {
          rgb = coolWarm(range > 0 ? d / range : 0);
          if (d > 0) tally.positive += 1;
          else if (d < 0) tally.negative += 1;
        }
      }
      colors.set([linear(rgb[0] / 255), linear(rgb[1] / 255), linear(rgb[2] / 255)], 3 * i);
    }
    this.replace('deviation', positions, colors, 4);
    this.counts.deviation = n;
    this.counts.deviationTally = tally;
    this.counts.deviationRange = range;
    this.render();
  }

  async loadDense(arrayBuffer) {
    const geometry = new PLYLoader().parse(arrayBuffer);
    const positions = geometry.getAttribute('position').array;
    const color = geometry.getAttribute('color');
    const colors = new Float32Array(positions.length).fill(0.8);
    if (color) {
      // The loader hands linear colours (from the file's sRGB bytes), as the sparse cloud's.
      for (let i = 0; i < color.count; ++i) colors.set([color.getX(i), color.getY(i), color.getZ(i)], 3 * i);
    }
    this.replace('dense', new Float32Array(positions), colors, 1.5);
    this.counts.dense = positions.length / 3;
    const mean = [0, 0, 0];
    for (let i = 0; i < colors.length; ++i) mean[i % 3] += colors[i] / this.counts.dense;
    this.counts.denseMeanLinear = mean; // Mean of the linear colours (tests compare it).
    this.render();
  }
}
