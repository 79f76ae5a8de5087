// The phone capture page (/capture): films with the rear camera, keeps the sharp and novel
// frames (selector-worker.js), queues them in IndexedDB and uploads them to the job with
// the accelerometer samples, and shows the shared model growing below the camera view.
// ?job=ID picks the job; #code=CODE joins through a link; ?autostart=1 starts at once (a
// phone on a pole or a rig, and the browser tests).
import { api, ApiError, askLogin, forgetToken, joinFromFragment, storedToken, tokenForJob } from './api.js';
import { ModelCopy } from './model.js';
import { openQueueDb, UploadQueue } from './upload-queue.js';
import { ModelView } from './view3d.js';

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
const jobParam = params.get('job') || '';
const state = {
  job: /^\d+$/.test(jobParam) ? Number(jobParam) : 0,
  token: '',
  device: 0,
  session: 0,
  capturing: false,
  analysed: 0,
  selected: 0,
  registered: 0,
  failed: 0,
  failures: [],
  counter: 0,
  decisions: [],
  motion: [],
  lastMotionWarning: 0,
  analysisMs: [],
};
let queue = null;
let model = null;
let view = null;
let worker = null;
let settings = null;
let stream = null;

function showError(message) {
  $('error').textContent = message;
}

function setConnection(text, ok) {
  const pill = $('connection');
  pill.textContent = text;
  pill.className = `pill ${ok ? 'ok' : 'bad'}`;
}

async function authenticate() {
  try {
    const joined = await joinFromFragment();
    if (joined) state.job = joined.job.id;
  } catch (error) {
    if (error instanceof ApiError && error.status === 401) {
      throw new Error('This capture link is unknown, has expired or was revoked: ask for a new one.');
    }
    throw error;
  }
  for (;;) {
    state.token = storedToken(state.job) || (await askLogin($('login')));
    try {
      const me = await api('/me', { token: state.token });
      if (me.job) state.job = me.job;
      return me;
    } catch (error) {
      if (!(error instanceof ApiError) || error.status !== 401) throw error;
      forgetToken(state.job);
    }
  }
}

async function chooseJob() {
  const { jobs } = await api('/jobs', { token: state.token });
  if (!state.job) {
    if (!jobs.length) throw new Error('No job is shared with you yet.');
    state.job = jobs[jobs.length - 1].id;
  }
  const job = jobs.find((j) => j.id === state.job);
  if (!job) throw new Error(`Job ${state.job} is not shared with you.`);
  $('job-name').textContent = job.name;
  document.title = `Piazza capture: ${job.name}`;
}

// The device as the browser describes it, corrected once by the user and remembered.
function guessDevice() {
  const ua = navigator.userAgent;
  let manufacturer = '';
  let model = 'browser';
  let os = navigator.platform || '';
  const android = ua.match(/Android ([\d.]+);\s*([^;)]+?)(?: Build|\))/);
  if (android) {
    os = `Android ${android[1]}`;
    model = android[2].trim();
  } else if (/iPhone|iPad/.test(ua)) {
    manufacturer = 'Apple';
    model = /iPad/.test(ua) ? 'iPad' : 'iPhone';
    const version = ua.match(/OS (\d+[_\d]*)/);
    os = version ? `iOS ${version[1].replace(/_/g, '.')}` : 'iOS';
  } else if (/HeadlessChrome|Chrome/.test(ua)) {
    model = /HeadlessChrome/.test(ua) ? 'Headless Chrome' : 'Chrome';
  }
  // Two phones of the same model under one account stay two devices (two colours, two
  // calibration groups): a short tag drawn once on this phone.
  const tag = Array.from(crypto.getRandomValues(new Uint8Array(2)), (b) => b.toString(16).padStart(2, '0')).join('');
  return { manufacturer, model: `${model} ${tag}`, os };
}

function ensureDeviceDetails() {
  const saved = localStorage.getItem('piazza.device');
  if (saved) return Promise.resolve(JSON.parse(saved));
  const guess = guessDevice();
  if (params.get('autostart') === '1') {
    localStorage.setItem('piazza.device', JSON.stringify(guess));
    return Promise.resolve(guess);
  }
  return new Promise((resolve) => {
    const form = $('device-form');
    for (const [key, value] of Object.entries(guess)) form.elements[key].value = value;
    $('device').hidden = false;
    form.onsubmit = (event) => {
      event.preventDefault();
      const details = {
        manufacturer: form.elements.manufacturer.value.trim(),
        model: form.elements.model.value.trim(),
        os: form.elements.os.value.trim(),
      };
      localStorage.setItem('piazza.device', JSON.stringify(details));
      $('device').hidden = true;
      resolve(details);
    };
  });
}

function startWorker() {
  return new Promise((resolve, reject) => {
    worker = new Worker('/assets/selector-worker.js');
    worker.onmessage = (event) => {
      if (event.data.type === 'ready') resolve();
      else if (event.data.type === 'error' && event.data.id === undefined) reject(new Error(event.data.error));
    };
    worker.onerror = (event) => reject(new Error(`the frame selector did not start: ${event.message}`));
    worker.postMessage({ type: 'options', options: settings.selector });
  });
}

function analyse(image, time) {
  return new Promise((resolve, reject) => {
    const id = ++state.analysed;
    worker.onmessage = (event) => {
      if (event.data.id !== id) return;
      if (event.data.type === 'error') reject(new Error(event.data.error));
      else resolve(event.data.decision);
    };
    worker.postMessage({ type: 'frame', id, image, time }, [image.data.buffer]);
  });
}

function onMotion(event) {
  const a = event.accelerationIncludingGravity;
  if (a && a.x !== null) {
    state.motion.push([a.x, a.y, a.z]);
    if (state.motion.length > 50) state.motion.shift();
  }
  const r = event.rotationRate;
  if (r && r.alpha !== null) {
    const rate = Math.hypot(r.alpha || 0, r.beta || 0, r.gamma || 0);
    if (rate > (settings.max_rotation_deg_s || 90)) warn('Turning too fast for sharp frames: slow down');
  }
}

function warn(message) {
  const now = performance.now();
  $('warning').textContent = message;
  $('warning').hidden = false;
  clearTimeout(warn.timer);
  warn.timer = setTimeout(() => { $('warning').hidden = true; }, 1500);
  if (now - state.lastMotionWarning > 1500) {
    state.lastMotionWarning = now;
    if (navigator.vibrate) navigator.vibrate(80); // Missing on iOS: the visual warning only.
  }
}

async function encodeFrame(bitmap) {
  const scale = Math.min(1, settings.max_image_size / Math.max(bitmap.width, bitmap.height));
  const canvas = document.createElement('canvas');
  canvas.width = Math.round(bitmap.width * scale);
  canvas.height = Math.round(bitmap.height * scale);
  canvas.getContext('2d').drawImage(bitmap, 0, 0, canvas.width, canvas.height);
  return new Promise((resolve) => canvas.toBlob(resolve, 'image/jpeg', 0.92));
}

async function captureLoop() {
  const analysisCanvas = document.createElement('canvas');
  const context = analysisCanvas.getContext('2d', { willReadFrequently: true });
  const video = $('video');
  const period = 1000 / settings.analysis_fps;
  while (state.capturing) {
    const started = performance.now();
    if (video.readyState >= 2 && video.videoWidth > 0) {
      const bitmap = await createImageBitmap(video);
      const time = (performance.timeOrigin + performance.now()) / 1000;
      const width = Math.min(settings.selector.analysis_width, bitmap.width);
      const height = Math.round((bitmap.height * width) / bitmap.width);
      analysisCanvas.width = width;
      analysisCanvas.height = height;
      context.drawImage(bitmap, 0, 0, width, height);
      const decision = await analyse(context.getImageData(0, 0, width, height), time);
      state.analysisMs.push(decision.ms);
      if (state.analysisMs.length > 30) state.analysisMs.shift();
      state.decisions.push(decision.reason);
      if (state.decisions.length > 6) state.decisions.shift();
      if (state.decisions.length === 6 && state.decisions.every((r) => r === 'blurred')) {
        warn('Frames are blurred: move slower, or add light');
      }
      $('last-decision').textContent =
        `${decision.reason} (sharpness ${decision.sharpness.toFixed(0)}, overlap ${(100 * decision.overlap).toFixed(0)} %, ${decision.ms.toFixed(0)} ms)`;
      if (decision.selected && state.capturing) {
        const blob = await encodeFrame(bitmap);
        const index = ++state.counter;
        localStorage.setItem(`piazza.counter.${state.session}`, String(index));
        const frameId = `web-${state.device}-${state.session}-${state.sessionTag}-${String(index).padStart(5, '0')}`;
        const metadata = { frame_id: frameId, session: state.session, capture_time: time };
        if (state.motion.length) metadata.accelerometer = state.motion.slice(-20);
        state.motion = [];
        await queue.add({ frame_id: frameId, job: state.job, session: state.session, blob, metadata });
        ++state.selected;
      }
      bitmap.close();
      updateCounters();
    }
    await new Promise((resolve) => setTimeout(resolve, Math.max(0, period - (performance.now() - started))));
  }
}

async function start() {
  if (state.capturing) return;
  $('start').disabled = true;
  try {
    if (typeof DeviceMotionEvent !== 'undefined' && typeof DeviceMotionEvent.requestPermission === 'function') {
      await DeviceMotionEvent.requestPermission().catch(() => 'denied'); // iOS: asked on the tap.
    }
    window.addEventListener('devicemotion', onMotion);
    stream = await navigator.mediaDevices.getUserMedia({
      audio: false,
      video: { facingMode: { ideal: 'environment' }, width: { ideal: settings.max_image_size }, height: { ideal: Math.round(settings.max_image_size * 9 / 16) } },
    });
    $('video').srcObject = stream;
    await $('video').play();
    const session = await api(`/jobs/${state.job}/sessions`, { method: 'POST', body: { device: state.device }, token: state.token });
    state.session = session.id;
    // Frame ids nobody else can guess, so no other holder of the link can take one first.
    state.sessionTag = Array.from(crypto.getRandomValues(new Uint8Array(4)), (b) => b.toString(16).padStart(2, '0')).join('');
    state.counter = 0;
    state.capturing = true;
    $('stop').disabled = false;
    state.loop = captureLoop().catch((error) => {
      showError(`Capture stopped: ${error.message}`);
      stop();
    });
  } catch (error) {
    showError(`Cannot start: ${error.message}`);
    stream?.getTracks().forEach((track) => track.stop());
    window.removeEventListener('devicemotion', onMotion);
    $('start').disabled = false;
  }
}

async function stop() {
  if (!state.capturing) return;
  state.capturing = false;
  $('stop').disabled = true;
  window.removeEventListener('devicemotion', onMotion);
  // A frame being encoded when Stop was tapped is still queued before the session ends.
  await state.loop;
  stream?.getTracks().forEach((track) => track.stop());
  const session = state.session;
  // The session ends once its frames are all at the hub (a reload resumes them first).
  const end = async () => {
    const left = (await queue.pending()).filter((f) => f.session === session);
    if (left.length) return setTimeout(end, 1000);
    try {
      await api(`/jobs/${state.job}/sessions/${session}/end`, { method: 'POST', token: state.token });
    } catch {
      setTimeout(end, 2000);
      return undefined;
    }
    $('start').disabled = false;
    return undefined;
  };
  end();
}

async function updateCounters() {
  const waiting = (await queue.pending()).length;
  $('n-analysed').textContent = state.analysed;
  $('n-selected').textContent = state.selected;
  $('n-queued').textContent = waiting;
  $('n-uploaded').textContent = queue.uploaded;
  $('n-registered').textContent = state.registered;
  $('n-failed').textContent = state.failed;
  if (queue.lastError) setConnection(queue.needsLogin.size ? queue.lastError : `hub unreachable, ${waiting} waiting`, false);
}

// Applies the hub's changes to the model copy and redraws the preview.
async function refreshModel() {
  if (!(await model.poll())) return;
  // The model's device ids are the engine's; this phone's frames are known by their names.
  const prefix = `web-${state.device}-`;
  const own = [...model.cameras.values()].filter((c) => c.name.startsWith(prefix)).map((c) => c.image);
  view.setModel(model, new Set(own.sort((a, b) => a - b).slice(-5)));
  $('model-info').textContent =
    `model ${model.version}: ${model.cameras.size} cameras, ${model.info.num_points} points, ${model.info.models} model(s)`;
}

async function followHub() {
  try {
    const { frames } = await api(`/jobs/${state.job}/frames`, { token: state.token });
    const mine = frames.filter((f) => f.device === state.device);
    state.registered = mine.filter((f) => f.state === 'registered').length;
    const failed = mine.filter((f) => f.state === 'failed');
    state.failed = failed.length;
    $('failures').replaceChildren(...failed.slice(-5).map((f) => {
      const item = document.createElement('li');
      item.textContent = `${f.frame_id}: ${f.reason}`;
      return item;
    }));
    await refreshModel();
    if (!queue.lastError) setConnection('connected', true);
  } catch (error) {
    setConnection('hub unreachable', false);
  }
  updateCounters();
}

// Over HTTPS with the hub's own certificate: nothing (not even the join code) is sent until
// the user has compared the fingerprint the link carries with the browser's.
function confirmTrust() {
  const fingerprint = params.get('fp');
  if (location.protocol !== 'https:' || !fingerprint) return Promise.resolve();
  if (sessionStorage.getItem('piazza.trusted') === fingerprint) return Promise.resolve();
  $('trust').hidden = false;
  const text = document.createElement('p');
  text.textContent =
    `This hub uses its own certificate. Before you trust it, check that its SHA-256 fingerprint (the padlock, then certificate details) is ${fingerprint}, as the hub's window shows.`;
  const button = document.createElement('button');
  button.id = 'trust-ok';
  button.type = 'button';
  button.textContent = 'The fingerprints match';
  $('trust').replaceChildren(text, button);
  return new Promise((resolve) => {
    button.onclick = () => {
      sessionStorage.setItem('piazza.trusted', fingerprint);
      button.remove();
      resolve();
    };
  });
}

// Retries a start-up step while the hub cannot be reached (a fetch that fails to connect
// throws a TypeError); answers from the hub, good or bad, end the wait.
async function whenReachable(step) {
  for (let delay = 1000; ; delay = Math.min(delay * 2, 8000)) {
    try {
      return await step();
    } catch (error) {
      if (!(error instanceof TypeError)) throw error;
      setConnection('hub unreachable, retrying', false);
      await new Promise((resolve) => setTimeout(resolve, delay));
    }
  }
}

async function main() {
  if (jobParam && !/^\d+$/.test(jobParam)) {
    throw new Error('This is an old link (it names the job): ask for a new capture link.');
  }
  await confirmTrust();
  await whenReachable(authenticate);
  await whenReachable(chooseJob);
  settings = await whenReachable(() => api('/capture/settings', { token: state.token }));
  const details = await ensureDeviceDetails();
  const device = await whenReachable(() => api('/devices', { method: 'POST', body: details, token: state.token }));
  state.device = device.id;
  queue = new UploadQueue(await openQueueDb(), tokenForJob, updateCounters);
  queue.kick(); // Frames left from before a reload go first.
  model = new ModelCopy(state.job, state.token, settings.preview_points);
  view = new ModelView($('preview'));
  $('main').hidden = false;
  $('start').onclick = start;
  $('stop').onclick = stop;
  await startWorker();
  setInterval(followHub, 1500);
  followHub();
  if (params.get('autostart') === '1') start();
}

// For the browser tests and for debugging from the console.
window.piazzaCapture = {
  state: () => ({ ...state, loop: undefined, token: undefined, uploaded: queue?.uploaded ?? 0, duplicates: queue?.duplicates ?? 0, lastError: queue?.lastError ?? '' }),
  stop,
  pending: async () => (queue ? (await queue.pending()).length : -1),
  refused: async () => (queue ? (await queue.all()).filter((f) => f.state === 'failed').map((f) => `${f.frame_id}: ${f.error}`) : []),
  done: async () => (queue ? (await queue.all('done')).map((f) => f.frame_id) : []),
  doneRecords: async () => (queue ? queue.all('done') : []),
  poll: async () => { await refreshModel(); return model.summary(); },
  view: () => view?.counts,
};

main().catch((error) => showError(error.message));
