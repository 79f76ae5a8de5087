// A copy of a job's sparse model kept up to date from GET /jobs/{job}/model?since=V: the
// first answer is the whole model, later ones only what changed (docs/protocol.md).
import { api } from './api.js';

export class ModelCopy {
  constructor(job, token, maxPoints = 50000) {
    this.job = job;
    this.token = token;
    this.maxPoints = maxPoints;
    this.version = 0;
    this.cameras = new Map(); // image id -> camera record
    this.points = new Map(); // point id -> {xyz, rgb, devices}
    this.devices = {};
    this.info = {};
  }

  apply(answer) {
    if (answer.changed === false) return false;
    if (!answer.delta) {
      this.cameras.clear();
      this.points.clear();
    }
    for (const id of answer.removed_cameras || []) this.cameras.delete(id);
    for (const id of answer.removed_points || []) this.points.delete(id);
    for (const camera of answer.cameras || []) this.cameras.set(camera.image, camera);
    const points = answer.points || { id: [] };
    for (let i = 0; i < points.id.length; ++i) {
      this.points.set(points.id[i], {
        xyz: points.xyz.slice(3 * i, 3 * i + 3),
        rgb: points.rgb.slice(3 * i, 3 * i + 3),
        devices: points.devices[i],
      });
    }
    if (answer.devices) this.devices = answer.devices;
    this.version = answer.version;
    this.info = { models: answer.models, frames: answer.frames, num_points: answer.num_points };
    return true;
  }

  // One poll at a time: a second call while one is on its way shares its answer. A delta
  // built on another version than this copy's is dropped and the next poll asks for all.
  poll() {
    if (!this.inFlight) {
      this.inFlight = this.fetchChanges().finally(() => { this.inFlight = null; });
    }
    return this.inFlight;
  }

  async fetchChanges() {
    const base = this.version;
    const since = base ? `&since=${base}` : '';
    const answer = await api(`/jobs/${this.job}/model?max_points=${this.maxPoints}${since}`, { token: this.token });
    if (answer.version === 0 && !answer.cameras) return false;
    if (answer.delta && answer.since !== this.version) {
      this.version = 0;
      return false;
    }
    return this.apply(answer);
  }

  // Plain data for comparisons (tests) and downloads.
  summary() {
    const cameras = [...this.cameras.values()]
      .map((c) => ({ image: c.image, name: c.name, device: c.device, qvec: c.qvec, tvec: c.tvec }))
      .sort((a, b) => a.image - b.image);
    const points = [...this.points.keys()].sort((a, b) => a - b);
    return { version: this.version, cameras, points };
  }
}

// Camera centre in world coordinates from COLMAP's cam-from-world (qvec w x y z, tvec).
export function rotationOf(q) {
  const [w, x, y, z] = q;
  return [
    [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
  ];
}

// World point of camera coordinates p: R^T (p - t).
export function cameraToWorld(R, t, p) {
  const d = [p[0] - t[0], p[1] - t[1], p[2] - t[2]];
  return [0, 1, 2].map((i) => R[0][i] * d[0] + R[1][i] * d[1] + R[2][i] * d[2]);
}
