// The capture page's frame selector, in a worker so the camera view never stutters. The same
// rules as core/capture/frame_selector.cc (the CLI phone), with the thresholds the hub sends
// (GET /api/v1/capture/settings, taken from FrameSelectorOptions): a frame is kept when it is
// sharp (variance of the Laplacian at the analysis width, against the sharpest recent frame)
// and novel (fewer than max_overlap of the last kept frame's ORB keypoints found again by
// mutual best Hamming match), or sharp and max_interval_s after the last kept one.
/* global cv, importScripts */
importScripts('opencv.js');

let options = null;
let recent = [];
let lastDescriptors = null;
let lastKeypoints = 0;
let lastTime = 0;
let selected = 0;

// In a worker OpenCV.js's loader leaves its factory in `cv`; the runtime is ready when the
// module's onRuntimeInitialized fires.
const ready = new Promise((resolve, reject) => {
  if (typeof cv === 'undefined') reject(new Error('OpenCV.js did not load'));
  else if (typeof cv === 'function') {
    self.Module = { onRuntimeInitialized: () => resolve() };
    self.cv = cv();
  } else if (cv.Mat) resolve();
  else cv.onRuntimeInitialized = () => resolve();
});

function sharpnessOf(grey) {
  const laplacian = new cv.Mat();
  const mean = new cv.Mat();
  const deviation = new cv.Mat();
  cv.Laplacian(grey, laplacian, cv.CV_32F);
  cv.meanStdDev(laplacian, mean, deviation);
  const s = deviation.data64F[0];
  laplacian.delete();
  mean.delete();
  deviation.delete();
  return s * s;
}

function offer(image, time) {
  const rgba = cv.matFromImageData(image);
  const grey = new cv.Mat();
  cv.cvtColor(rgba, grey, cv.COLOR_RGBA2GRAY);
  rgba.delete();
  const decision = { selected: false, reason: '', sharpness: sharpnessOf(grey), overlap: 0 };
  const recentMax = recent.length ? Math.max(...recent) : decision.sharpness;
  recent.push(decision.sharpness);
  if (recent.length > options.sharpness_window) recent.shift();
  const sharp = decision.sharpness >= options.min_sharpness &&
    decision.sharpness >= options.min_sharpness_ratio * recentMax;
  if (!sharp) {
    grey.delete();
    decision.reason = 'blurred';
    return decision;
  }
  const first = selected === 0;
  if (!first && time - lastTime < options.min_interval_s) {
    grey.delete();
    decision.reason = 'too soon';
    return decision;
  }
  const orb = new cv.ORB(options.num_orb_features);
  const keypoints = new cv.KeyPointVector();
  const descriptors = new cv.Mat();
  const mask = new cv.Mat();
  orb.detectAndCompute(grey, mask, keypoints, descriptors);
  orb.delete();
  mask.delete();
  grey.delete();
  const numKeypoints = keypoints.size();
  keypoints.delete();
  if (!first) {
    let matched = 0;
    if (descriptors.rows > 0 && lastDescriptors && lastDescriptors.rows > 0) {
      const matcher = new cv.BFMatcher(cv.NORM_HAMMING, true);
      const matches = new cv.DMatchVector();
      matcher.match(lastDescriptors, descriptors, matches);
      for (let i = 0; i < matches.size(); ++i) {
        if (matches.get(i).distance <= options.max_hamming_distance) ++matched;
      }
      matches.delete();
      matcher.delete();
    }
    decision.overlap = lastKeypoints ? matched / lastKeypoints : 0;
    if (decision.overlap < options.max_overlap) decision.reason = 'novel';
    else if (time - lastTime >= options.max_interval_s) decision.reason = 'interval';
    else {
      descriptors.delete();
      decision.reason = 'not novel';
      return decision;
    }
  } else {
    decision.reason = 'first';
  }
  decision.selected = true;
  if (lastDescriptors) lastDescriptors.delete();
  lastDescriptors = descriptors;
  lastKeypoints = numKeypoints;
  lastTime = time;
  ++selected;
  return decision;
}

self.onmessage = async (event) => {
  const message = event.data;
  try {
    await ready;
    if (message.type === 'options') {
      options = message.options;
      recent = [];
      lastKeypoints = 0;
      selected = 0;
      if (lastDescriptors) lastDescriptors.delete();
      lastDescriptors = null;
      self.postMessage({ type: 'ready' });
      return;
    }
    const started = performance.now();
    const decision = offer(message.image, message.time);
    decision.ms = performance.now() - started;
    self.postMessage({ type: 'decision', id: message.id, decision });
  } catch (error) {
    self.postMessage({ type: 'error', id: message.id, error: String(error && error.message ? error.message : error) });
  }
};
