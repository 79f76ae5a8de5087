// The capture page and the viewer in a real browser (headless Chromium through its DevTools
// protocol, puppeteer-core), against a real `piazza serve` on loopback, with a fake camera
// playing a video the project renders. What it checks (each a failure when it does not hold):
//   - the page selects fewer frames than it analyses, uploads them, and they register;
//   - the hub is stopped for 10 s mid-capture and the page reloaded meanwhile: every selected
//     frame ends at the hub exactly once (no frame lost, none stored twice);
//   - the page's copy of the model (built from `since` deltas) equals the hub's model;
//   - the viewer, opened through a view link, shows the job's cameras and points;
//   - the owner's viewer uploads a survey, compares the dense cloud to it and draws the map;
//   - a join link opens only its job, a revoked or expired one gets 401, neither tokens nor
//     codes reach the hub's log, and pages carry a Content-Security-Policy.
// Usage: node capture_page_test.mjs PIAZZA_BINARY WORK_DIR [SCREENSHOT_DIR]
import { execFileSync, spawn } from 'node:child_process';
import { createServer } from 'node:net';
import { mkdirSync, readFileSync, rmSync, writeFileSync, existsSync } from 'node:fs';
import { join } from 'node:path';
import puppeteer from 'puppeteer-core';

const [piazza, work, screenshots] = process.argv.slice(2);
if (!piazza || !work) {
  console.error('usage: node capture_page_test.mjs PIAZZA_BINARY WORK_DIR [SCREENSHOT_DIR]');
  process.exit(2);
}
const chromium = process.env.PIAZZA_CHROMIUM || '/usr/bin/chromium';
const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));
const failures = [];
function check(condition, message) {
  console.log(`${condition ? 'ok  ' : 'FAIL'} ${message}`);
  if (!condition) failures.push(message);
}
function log(message) {
  console.log(`[${new Date().toISOString().slice(11, 19)}] ${message}`);
}

rmSync(work, { recursive: true, force: true });
mkdirSync(work, { recursive: true });
const data = join(work, 'data');
const run = (args) => execFileSync(piazza, args, { encoding: 'utf8', stdio: ['ignore', 'pipe', 'pipe'] });

// A phone's walk around the demo object, as a video: each frame held three video frames.
log('rendering the synthetic phone video');
run(['synth', '--output', join(work, 'synth'), '--preset', 'object', '--devices', '1', '--frames', '40',
  '--arc', '160', '--seed', '5', '--no-depth', '--video']);
const y4m = join(work, 'phone.y4m');
execFileSync('ffmpeg', ['-loglevel', 'error', '-y', '-i', join(work, 'synth/videos/phone1.avi'),
  '-pix_fmt', 'yuv420p', '-r', '12', y4m]);

writeFileSync(join(work, 'password'), 'correct horse battery\n');
run(['user', 'add', '--data', data, '--name', 'alice', '--password-file', join(work, 'password')]);
run(['user', 'add', '--data', data, '--name', 'bob', '--password-file', join(work, 'password')]);

const port = await new Promise((resolve) => {
  const server = createServer().listen(0, '127.0.0.1', () => {
    const { port: p } = server.address();
    server.close(() => resolve(p));
  });
});
const base = `http://127.0.0.1:${port}`;
let hubLog = '';
let hub = null;
async function startHub(extra = []) {
  const before = hubLog.split('listening on').length;
  hub = spawn(piazza, ['serve', '--data', data, '--listen', `127.0.0.1:${port}`, ...extra], { stdio: ['ignore', 'pipe', 'pipe'] });
  hub.stdout.on('data', (chunk) => { hubLog += chunk; });
  hub.stderr.on('data', (chunk) => { hubLog += chunk; });
  for (let i = 0; i < 200; ++i) {
    if (hubLog.split('listening on').length > before + 1) return; // The log line and the printed one.
    await sleep(100);
  }
  throw new Error(`the hub did not start: ${hubLog.slice(-500)}`);
}
async function stopHub() {
  const exited = new Promise((resolve) => hub.once('exit', resolve));
  hub.kill('SIGTERM');
  await exited;
}
async function hubApi(path, token, options = {}) {
  const response = await fetch(`${base}/api/v1${path}`, {
    ...options,
    headers: { ...(token ? { Authorization: `Bearer ${token}` } : {}), 'Content-Type': 'application/json' },
  });
  return { status: response.status, body: await response.json().catch(() => ({})) };
}

const link = (args) => run(['link', '--data', data, '--user', 'alice', '--hub', base, ...args]).trim();
const captureLink = link(['--job', 'walk']);
const otherLink = link(['--job', 'other']);
const viewLink = link(['--job', 'walk', '--view']);
const codes = [captureLink, otherLink, viewLink].map((l) => l.split('#code=')[1]);
check(captureLink.includes('/capture?job=') && codes.every((c) => c && c.length === 64), `piazza link prints capture and view links (${captureLink.replace(/#code=.*/, '#code=...')})`);

await startHub();
const alice = (await hubApi('/login', null, { method: 'POST', body: JSON.stringify({ name: 'alice', password: 'correct horse battery' }) })).body.token;
const jobs = (await hubApi('/jobs', alice)).body.jobs;
const walk = jobs.find((j) => j.name === 'walk');
const other = jobs.find((j) => j.name === 'other');
const expiring = await hubApi(`/jobs/${walk.id}/links`, alice, { method: 'POST', body: JSON.stringify({ kind: 'capture', expires_hours: 0.0003 }) });
check(expiring.status === 201 && expiring.body.path.startsWith(`/capture?job=${walk.id}#code=`), 'the owner makes a link through the API');
codes.push(expiring.body.code); // Valid about a second.

const browser = await puppeteer.launch({
  executablePath: chromium,
  headless: true,
  args: ['--no-sandbox', '--disable-gpu', '--disable-background-networking', '--disable-component-update',
    '--no-first-run', '--use-fake-ui-for-media-stream', '--use-fake-device-for-media-stream',
    `--use-file-for-fake-video-capture=${y4m}`, '--enable-unsafe-swiftshader', '--window-size=900,1400'],
  acceptInsecureCerts: true, // The hub's self-signed certificate, in the HTTPS part only.
});
try {
  const page = await browser.newPage();
  await page.setViewport({ width: 420, height: 1100 });
  const consoleErrors = [];
  // Script errors and refused requests count; failed connections while the hub is down
  // are expected (the queue retries them).
  page.on('console', (message) => {
    if (message.type() === 'error' && !message.text().startsWith('Failed to load resource')) consoleErrors.push(message.text());
  });
  page.on('response', (r) => { if (r.status() >= 400) consoleErrors.push(`${r.status()} ${r.url().replace(/#.*/, '')}`); });
  page.on('pageerror', (error) => consoleErrors.push(String(error)));
  const [pageUrl, fragment] = captureLink.split('#');
  const response = await page.goto(`${pageUrl}&autostart=1#${fragment}`);
  const csp = response.headers()['content-security-policy'] || '';
  check(csp.includes("script-src 'self'") && !csp.includes('unsafe-eval'), `the capture page's CSP allows only the hub's scripts (${csp.slice(0, 60)}...)`);

  const state = () => page.evaluate(() => (window.piazzaCapture ? window.piazzaCapture.state() : null));
  const waitFor = async (what, predicate, seconds) => {
    const until = Date.now() + seconds * 1000;
    for (;;) {
      const s = await state().catch(() => null);
      if (s && predicate(s)) return s;
      if (Date.now() > until) {
        const shown = await page.evaluate(() => `${document.getElementById('error').textContent} / ${document.getElementById('connection').textContent}`).catch(() => '');
        throw new Error(`timed out waiting for ${what}: ${JSON.stringify(s && { analysed: s.analysed, selected: s.selected, uploaded: s.uploaded, error: s.lastError })} page: ${shown}; console: ${consoleErrors.join(' | ')}`);
      }
      await sleep(250);
    }
  };
  let s = await waitFor('4 uploaded frames', (x) => x.uploaded >= 4, 90);
  check(!(await page.url()).includes('code='), 'the join code leaves the address bar once used');
  log(`uploaded ${s.uploaded} of ${s.selected} selected, ${s.analysed} analysed; stopping the hub for 10 s`);
  const token = await page.evaluate(() => Object.entries(localStorage).find(([k]) => k.startsWith('piazza.token.job.'))?.[1]);

  await stopHub();
  await sleep(10000);
  const whileDown = await state();
  const pendingWhileDown = await page.evaluate(() => window.piazzaCapture.pending());
  log(`hub down 10 s: ${whileDown.selected} selected, ${whileDown.uploaded} uploaded, ${pendingWhileDown} waiting in IndexedDB; closing the page`);
  check(whileDown.selected > s.selected && pendingWhileDown > 0, `the page keeps selecting while the hub is down (${whileDown.selected - s.selected} more, ${pendingWhileDown} waiting)`);
  await page.goto('about:blank');
  await startHub();
  log('hub back; opening the capture page again');
  await page.goto(`${pageUrl}&autostart=1`);
  s = await waitFor('capture after the restart', (x) => x.capturing && x.uploaded >= 3, 90);
  // A phone turned too fast: a visual warning and a vibration; its accelerometer samples go
  // with the next selected frame.
  const warned = await page.evaluate(async () => {
    window.vibrations = [];
    navigator.vibrate = (ms) => { window.vibrations.push(ms); return true; };
    // For 2 s: the page vibrates at most once in 1.5 s for any warning, and a blurred-frame
    // warning just before this turn may have taken that vibration.
    for (let i = 0; i < 125; ++i) {
      window.dispatchEvent(new DeviceMotionEvent('devicemotion', {
        accelerationIncludingGravity: { x: 0.3, y: 9.7, z: 0.5 }, rotationRate: { alpha: 150, beta: 40, gamma: 10 }, interval: 16,
      }));
      await new Promise((resolve) => setTimeout(resolve, 16));
    }
    return { shown: !document.getElementById('warning').hidden, text: document.getElementById('warning').textContent, vibrations: window.vibrations.length };
  });
  await sleep(2500);
  if (screenshots) await page.screenshot({ path: join(screenshots, 'screenshot-capture-page.png') });
  check(warned.shown && warned.vibrations >= 1, `a fast turn warns on screen and by vibration (${warned.text}; ${warned.vibrations} vibration(s))`);
  // Let the video run on for a while, then stop and let the queue drain.
  await sleep(12000);
  await page.evaluate(() => window.piazzaCapture.stop());
  const drainUntil = Date.now() + 90000;
  while ((await page.evaluate(() => window.piazzaCapture.pending())) > 0 && Date.now() < drainUntil) await sleep(500);
  s = await state();
  check(s.analysed > s.selected, `the page selects fewer frames than it analyses (${s.selected} of ${s.analysed} after reopening)`);
  const analysisMs = s.analysisMs.reduce((a, b) => a + b, 0) / Math.max(1, s.analysisMs.length);
  log(`frame analysis ${analysisMs.toFixed(1)} ms per frame on this machine (${(1000 / analysisMs).toFixed(0)} frames/s possible)`);
  check((await page.evaluate(() => window.piazzaCapture.pending())) === 0, 'the upload queue drains');
  const refused = await page.evaluate(() => window.piazzaCapture.refused());
  check(refused.length === 0, `the hub refused no selected frame (${refused.join(' | ')})`);

  // Wait for the job to go idle, then compare what the page sent with what the hub holds.
  for (const until = Date.now() + 300000; Date.now() < until;) {
    const { body } = await hubApi(`/jobs/${walk.id}`, alice);
    if (body.idle && body.queue === 0) break;
    await sleep(1000);
  }
  const sent = (await page.evaluate(() => window.piazzaCapture.done())).sort();
  const held = (await hubApi(`/jobs/${walk.id}/frames`, alice)).body.frames;
  const heldIds = held.map((f) => f.frame_id).sort();
  check(sent.length >= 8, `the page sent at least 8 frames (${sent.length})`);
  check(JSON.stringify(sent) === JSON.stringify(heldIds), `every selected frame is at the hub exactly once (${sent.length} sent, ${heldIds.length} held, ${new Set(heldIds).size} distinct)`);
  const withSamples = (await page.evaluate(() => window.piazzaCapture.doneRecords())).filter((r) => r.accelerometer > 0);
  check(withSamples.length >= 1, `accelerometer samples went with a selected frame (${withSamples.length} frame(s))`);
  const sessions = new Set(held.map((f) => f.session));
  check(sessions.size === 2, `reopening the page started a second acquisition session (${sessions.size})`);
  const registered = held.filter((f) => f.state === 'registered').length;
  check(registered >= 0.8 * held.length, `the page's frames register into the job (${registered} of ${held.length})`);

  const pageModel = await page.evaluate(() => window.piazzaCapture.poll());
  const hubModel = (await hubApi(`/jobs/${walk.id}/model?max_points=20000`, alice)).body;
  const hubCameras = hubModel.cameras.map((c) => ({ image: c.image, name: c.name, device: c.device, qvec: c.qvec, tvec: c.tvec })).sort((a, b) => a.image - b.image);
  check(pageModel.version === hubModel.version, `the page's model is at the hub's version (${pageModel.version} vs ${hubModel.version})`);
  check(JSON.stringify(pageModel.cameras) === JSON.stringify(hubCameras), `the page's cameras equal the hub's (${pageModel.cameras.length} vs ${hubCameras.length})`);
  check(JSON.stringify(pageModel.points) === JSON.stringify([...hubModel.points.id].sort((a, b) => a - b)), `the page's points equal the hub's (${pageModel.points.length} vs ${hubModel.points.id.length})`);
  const counts = await page.evaluate(() => window.piazzaCapture.view());
  check(counts.cameras === hubCameras.length && counts.points === hubModel.points.id.length, `the preview draws every camera and point (${counts.cameras}, ${counts.points})`);
  check(consoleErrors.length === 0, `no errors in the page's console (${consoleErrors.slice(0, 3).join(' | ')})`);

  // The viewer through a view link: the job's cameras and points, and no way to write.
  const viewer = await browser.newPage();
  await viewer.setViewport({ width: 1280, height: 800 });
  const viewerErrors = [];
  viewer.on('pageerror', (error) => viewerErrors.push(String(error)));
  await viewer.goto(viewLink);
  let viewCounts = null;
  for (const until = Date.now() + 30000; Date.now() < until; await sleep(300)) {
    viewCounts = await viewer.evaluate(() => window.piazzaViewer?.counts());
    if (viewCounts && viewCounts.cameras === hubCameras.length) break;
  }
  check(viewCounts && viewCounts.cameras === hubCameras.length && viewCounts.points === hubModel.points.id.length,
    `the viewer shows the job's cameras and points (${JSON.stringify(viewCounts)})`);
  const pixels = await viewer.evaluate(() => {
    const canvas = document.getElementById('view');
    const gl = canvas.getContext('webgl2') || canvas.getContext('webgl');
    const data = new Uint8Array(canvas.width * canvas.height * 4);
    gl.readPixels(0, 0, canvas.width, canvas.height, gl.RGBA, gl.UNSIGNED_BYTE, data);
    let lit = 0;
    for (let i = 0; i < data.length; i += 4) if (Math.abs(data[i] - 0x20) + Math.abs(data[i + 1] - 0x24) + Math.abs(data[i + 2] - 0x2a) > 30) ++lit;
    return lit / (data.length / 4);
  });
  check(pixels > 0.002, `the viewer's canvas draws the model (${(100 * pixels).toFixed(2)} % of pixels differ from the background)`);
  if (screenshots) await viewer.screenshot({ path: join(screenshots, 'screenshot-viewer.png') });

  // The model versions the hub kept: growing, the last one the final model; each opens in
  // the viewer and downloads as PLY.
  const versions = await viewer.evaluate(() => window.piazzaViewer.versions());
  const growing = versions.every((v, i) => i === 0 || (v.version > versions[i - 1].version && v.cameras >= versions[i - 1].cameras));
  check(versions.length >= 3 && growing, `the hub kept growing model versions (${versions.map((v) => `${v.version}:${v.cameras}`).join(' ')})`);
  check(versions.length > 0 && versions[versions.length - 1].version === hubModel.version && versions[versions.length - 1].cameras === hubCameras.length,
    'the last kept version is the final model');
  const first = await viewer.evaluate(() => window.piazzaViewer.showVersion(0));
  const firstCounts = await viewer.evaluate(() => window.piazzaViewer.counts());
  const finalImages = new Set(hubCameras.map((c) => c.image));
  check(first.cameras.length === versions[0].cameras && firstCounts.cameras === versions[0].cameras && first.cameras.every((c) => finalImages.has(c.image)),
    `the first version opens in the viewer (${firstCounts.cameras} cameras, ${firstCounts.points} points)`);
  const versionPly = await fetch(`${base}/api/v1/jobs/${walk.id}/versions/${versions[0].version}/ply`, { headers: { Authorization: `Bearer ${alice}` } });
  const plyHeader = Buffer.from(await versionPly.arrayBuffer()).subarray(0, 300).toString('latin1');
  check(versionPly.status === 200 && plyHeader.includes(`element vertex ${versions[0].points}`), `a version downloads as PLY (${plyHeader.match(/element vertex \d+/)})`);
  check((await hubApi(`/jobs/${walk.id}/versions/999999`, alice)).status === 404, 'a version that was not kept is 404');
  await viewer.evaluate(() => window.piazzaViewer.showLive());
  check(viewerErrors.length === 0, `no errors in the viewer (${viewerErrors.join(' | ')})`);
  const viewToken = await viewer.evaluate(() => Object.entries(localStorage).find(([k]) => k.startsWith('piazza.token.job.'))?.[1]);

  // Scope and revocation, through the API with the tokens the pages got.
  check((await hubApi(`/jobs/${other.id}`, token)).status === 403, 'a capture link\'s token cannot open another job');
  check((await hubApi('/jobs', token)).body.jobs.length === 1, 'a capture link\'s token lists only its job');
  check((await hubApi(`/jobs/${walk.id}/invitations`, token, { method: 'POST', body: JSON.stringify({ email: 'x@example.org' }) })).status === 403, 'a capture link cannot share the job');
  check((await hubApi(`/jobs/${walk.id}/sessions`, viewToken, { method: 'POST', body: JSON.stringify({ device: 1 }) })).status === 403, 'a view link cannot start a session');
  await sleep(1500);
  check((await hubApi('/join', null, { method: 'POST', body: JSON.stringify({ code: codes[3] }) })).status === 401, 'an expired link gets 401');
  const links = (await hubApi(`/jobs/${walk.id}/links`, alice)).body.links;
  const captureLinkId = links.find((l) => l.kind === 'capture').id;
  check((await hubApi(`/jobs/${walk.id}/links/${captureLinkId}`, alice, { method: 'DELETE' })).status === 200, 'the owner revokes the capture link');
  check((await hubApi('/me', token)).status === 401, 'a revoked link\'s token gets 401');
  check((await hubApi('/join', null, { method: 'POST', body: JSON.stringify({ code: codes[0] }) })).status === 401, 'a revoked link\'s code gets 401');
  check((await hubApi(`/jobs/${walk.id}/links`, viewToken)).status === 403, 'a view link cannot list links');

  // An invitation mail's link: bob logs in on the page, accepts, and sees the job.
  const invitation = (await hubApi(`/jobs/${walk.id}/invitations`, alice, { method: 'POST', body: JSON.stringify({ email: 'bob@example.org' }) })).body;
  check(invitation.link.startsWith('/invite#code='), `an invitation links to the hub's page (${invitation.link.replace(/code=.*/, 'code=...')})`);
  codes.push(invitation.code);
  const fresh = await browser.createBrowserContext();
  const invited = await fresh.newPage();
  await invited.goto(base + invitation.link);
  await invited.waitForSelector('form.login input[name=name]', { timeout: 20000 });
  // This hub's registration is closed: the page says so, and nothing is created.
  await invited.type('form.login input[name=name]', 'carol');
  await invited.type('form.login input[name=password]', 'another long password');
  await invited.click('form.login button.register');
  await invited.waitForFunction(() => document.querySelector('form.login .error').textContent.length > 0, { timeout: 10000 });
  const refusal = await invited.$eval('form.login .error', (p) => p.textContent);
  check(/regist/i.test(refusal), `the invitation page offers a new account, refused where registration is closed (${refusal})`);
  await invited.$eval('form.login', (form) => form.reset());
  await invited.type('form.login input[name=name]', 'bob');
  await invited.type('form.login input[name=password]', 'correct horse battery');
  await Promise.all([invited.waitForNavigation({ timeout: 30000 }), invited.click('form.login button')]);
  check(invited.url() === `${base}/jobs/${walk.id}`, `accepting opens the job's viewer (${invited.url()})`);
  let bobCounts = null;
  for (const until = Date.now() + 30000; Date.now() < until; await sleep(300)) {
    bobCounts = await invited.evaluate(() => window.piazzaViewer?.counts());
    if (bobCounts && bobCounts.cameras === hubCameras.length) break;
  }
  check(bobCounts && bobCounts.cameras === hubCameras.length, `the invited contributor sees the job (${JSON.stringify(bobCounts)})`);
  await fresh.close();

  // Over HTTPS with the hub's own certificate: the page shows the fingerprint to compare.
  await stopHub();
  await startHub(['--tls', '--dense-max-image-size', '320']);
  const printed = hubLog.match(/fingerprint ([0-9A-F:]{95})/);
  const tlsLink = link(['--job', 'walk']).replace('http://', 'https://');
  const tlsLinkFromCli = run(['link', '--data', data, '--user', 'alice', '--hub', `https://127.0.0.1:${port}`, '--job', 'walk']).trim();
  check(printed && tlsLinkFromCli.includes(`fp=${printed[1].replace(/:/g, '%3A')}#code=`), 'piazza link puts the certificate fingerprint in https links');
  codes.push(tlsLink.split('#code=')[1], tlsLinkFromCli.split('#code=')[1]);
  const secure = await browser.newPage();
  const secureErrors = [];
  secure.on('pageerror', (error) => secureErrors.push(String(error)));
  secure.on('console', (message) => { if (message.type() === 'error') secureErrors.push(message.text()); });
  secure.on('requestfailed', (request) => secureErrors.push(`${request.url().replace(/#.*/, '')}: ${request.failure()?.errorText}`));
  await secure.goto(tlsLinkFromCli);
  // Nothing goes to the hub before the user compared the fingerprints.
  await secure.waitForSelector('#trust-ok', { visible: true, timeout: 30000 });
  const trust = await secure.evaluate(() => document.getElementById('trust').textContent);
  check(printed && trust.includes(printed[1]), `over HTTPS the page shows the hub's fingerprint to check (${trust.slice(0, 70)}...)`);
  check((await secure.url()).includes('#code='), 'the join code is not used before the fingerprint is confirmed');
  await secure.click('#trust-ok');
  // A new phone (a new origin here) describes itself once, as the browser tells it.
  await secure.waitForSelector('#device-form input[name=model]', { visible: true, timeout: 30000 });
  const guessed = await secure.$eval('#device-form input[name=model]', (input) => input.value);
  check(/^Headless Chrome [0-9a-f]{4}$/.test(guessed), `the device form is filled from the user agent (${guessed})`);
  await secure.click('#device-form button');
  await secure.waitForFunction(() => document.getElementById('connection').textContent === 'connected', { timeout: 30000 })
    .catch(async () => {
      const shown = await secure.evaluate(() => `${document.getElementById('error').textContent} / ${document.getElementById('connection').textContent}`);
      throw new Error(`the HTTPS page did not connect: ${shown}; ${secureErrors.join(' | ')}`);
    });

  // The dense cloud in the viewer (small depth maps, to keep the test short).
  process.env.NODE_TLS_REJECT_UNAUTHORIZED = '0';
  const secureBase = `https://127.0.0.1:${port}`;
  const started = await fetch(`${secureBase}/api/v1/jobs/${walk.id}/dense`, { method: 'POST', headers: { Authorization: `Bearer ${alice}` } });
  check(started.status === 202, `a dense run starts (${started.status})`);
  let dense = {};
  for (const until = Date.now() + 400000; Date.now() < until; await sleep(2000)) {
    dense = await (await fetch(`${secureBase}/api/v1/jobs/${walk.id}/dense/status`, { headers: { Authorization: `Bearer ${alice}` } })).json();
    if (!dense.running && (dense.has_cloud || dense.error)) break;
  }
  check(dense.has_cloud && dense.points > 1000, `the dense cloud is ready (${dense.points} points${dense.error ? `, ${dense.error}` : ''})`);
  const viewerTls = await browser.newPage();
  await viewerTls.setViewport({ width: 1280, height: 800 });
  await viewerTls.goto(`${secureBase}${viewLink.slice(base.length)}`.replace(/#code=.*/, `#code=${codes[2]}`));
  await viewerTls.waitForSelector('#show-dense', { visible: true, timeout: 30000 });
  await viewerTls.click('#show-dense');
  let denseCounts = null;
  for (const until = Date.now() + 60000; Date.now() < until; await sleep(500)) {
    denseCounts = await viewerTls.evaluate(() => window.piazzaViewer?.counts());
    if (denseCounts && denseCounts.dense > 0) break;
  }
  check(denseCounts && denseCounts.dense === dense.points, `the viewer shows the dense cloud (${denseCounts && denseCounts.dense} of ${dense.points} points)`);
  // Its colours as the PLY holds them (binary, little endian; header names the layout).
  const ply = Buffer.from(await (await fetch(`${secureBase}/api/v1/jobs/${walk.id}/dense`, { headers: { Authorization: `Bearer ${alice}` } })).arrayBuffer());
  const headerEnd = ply.indexOf('end_header\n') + 'end_header\n'.length;
  const sizes = { double: 8, float: 4, uchar: 1, int: 4, uint: 4 };
  let stride = 0;
  const offsets = {};
  const types = {};
  for (const line of ply.subarray(0, headerEnd).toString().split('\n')) {
    const [word, type, name] = line.split(' ');
    if (word === 'property') { offsets[name] = stride; types[name] = type; stride += sizes[type]; }
  }
  // three.js works in linear light: the page's colours are the file's sRGB bytes made linear.
  const linear = (c) => (c <= 0.04045 ? c / 12.92 : ((c + 0.055) / 1.055) ** 2.4);
  const fileMean = ['red', 'green', 'blue'].map((name) => {
    let sum = 0;
    for (let i = 0; i < dense.points; ++i) sum += linear(ply[headerEnd + i * stride + offsets[name]] / 255);
    return sum / dense.points;
  });
  const colourError = Math.max(...fileMean.map((m, i) => Math.abs(m - denseCounts.denseMeanLinear[i])));
  check(colourError <= 0.002, `the viewer's dense colours are the cloud's (mean linear RGB ${denseCounts.denseMeanLinear.map((v) => v.toFixed(4))} vs ${fileMean.map((v) => v.toFixed(4))})`);
  if (screenshots) await viewerTls.screenshot({ path: join(screenshots, 'screenshot-viewer-dense.png') });

  // A deviation map in the owner's viewer. The survey is the dense cloud itself as a survey
  // would hold it: every other point, in georeferenced metres (a similarity away from the
  // model's frame), with 0.1 % of noise; uploaded and compared through the page's own form.
  const xyz = [];
  const at = (i, name) => (types[name] === 'double' ? ply.readDoubleLE(headerEnd + i * stride + offsets[name])
    : ply.readFloatLE(headerEnd + i * stride + offsets[name]));
  const lowCorner = [Infinity, Infinity, Infinity];
  const highCorner = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < dense.points; ++i) {
    ['x', 'y', 'z'].forEach((axis, k) => {
      lowCorner[k] = Math.min(lowCorner[k], at(i, axis));
      highCorner[k] = Math.max(highCorner[k], at(i, axis));
    });
  }
  const extent = Math.hypot(...highCorner.map((h, k) => h - lowCorner[k]));
  let seed = 7;
  const gauss = () => { // Box-Muller on a small deterministic generator.
    const uniform = () => { seed = (Math.imul(seed, 1103515245) + 12345) >>> 1; return (seed + 0.5) / 2147483648; };
    return Math.sqrt(-2 * Math.log(uniform())) * Math.cos(2 * Math.PI * uniform());
  };
  const [c, sn, scale] = [Math.cos(0.5), Math.sin(0.5), 40 / extent];
  for (let i = 0; i < dense.points; i += 2) {
    const [x, y, z] = ['x', 'y', 'z'].map((axis) => at(i, axis) + 0.001 * extent * gauss());
    xyz.push(`${(500000 + scale * (c * x - sn * y)).toFixed(4)} ${(5200000 + scale * (sn * x + c * y)).toFixed(4)} ${(300 + scale * z).toFixed(4)}`);
  }
  const surveyFile = join(work, 'survey.xyz');
  writeFileSync(surveyFile, `${xyz.join('\n')}\n`);
  const owner = await (await browser.createBrowserContext()).newPage();
  await owner.setViewport({ width: 1280, height: 800 });
  const ownerErrors = [];
  owner.on('pageerror', (error) => ownerErrors.push(String(error)));
  await owner.goto(`${secureBase}/jobs/${walk.id}`);
  await owner.waitForSelector('form.login input[name=name]', { timeout: 20000 });
  await owner.type('form.login input[name=name]', 'alice');
  await owner.type('form.login input[name=password]', 'correct horse battery');
  await owner.click('form.login button');
  await owner.waitForSelector('#inspect', { visible: true, timeout: 30000 });
  await (await owner.$('#survey-file')).uploadFile(surveyFile);
  await owner.click('#inspect');
  let shown = null;
  for (const until = Date.now() + 180000; Date.now() < until; await sleep(1000)) {
    shown = await owner.evaluate(() => window.piazzaViewer?.deviation());
    if (shown) break;
    const failed = await owner.evaluate(() => document.getElementById('inspection-info').textContent);
    if (/last run/.test(failed) && !/comparing/.test(failed)) break;
  }
  const viewStart = await fetch(`${secureBase}/api/v1/jobs/${walk.id}/inspection`, { method: 'POST', headers: { Authorization: `Bearer ${viewToken}` } });
  const viewSurvey = await fetch(`${secureBase}/api/v1/jobs/${walk.id}/survey?name=s.xyz`, { method: 'POST', headers: { Authorization: `Bearer ${viewToken}` }, body: '1 2 3\n' });
  check(viewStart.status === 403 && viewSurvey.status === 403, `a view link can neither upload a survey nor start an inspection (${viewSurvey.status}, ${viewStart.status})`);
  const inspection = (await (await fetch(`${secureBase}/api/v1/jobs/${walk.id}/inspection/status`, { headers: { Authorization: `Bearer ${alice}` } })).json());
  check(inspection.has_result, `the page's survey upload and comparison give a deviation map (${inspection.error || inspection.survey})`);
  if (inspection.has_result) {
    const { summary, alignment } = inspection.result;
    check(Math.abs(alignment.survey_from_model.scale / scale - 1) < 0.01, `the fit finds the survey's scale (${alignment.survey_from_model.scale.toPrecision(5)} vs ${scale.toPrecision(5)})`);
    check(summary.valid > summary.core_points / 2 && Math.abs(summary.median) < 0.002 * 40, `the map of a cloud against itself is flat (median ${summary.median} m, ${summary.valid} of ${summary.core_points} valid)`);
    const counts = await owner.evaluate(() => window.piazzaViewer.counts());
    check(shown && shown.points === summary.core_points && counts.deviation === summary.core_points && counts.deviationTally.valid === summary.valid,
      `the viewer shows the deviation map (${counts.deviation} points, ${counts.deviationTally?.valid} valid, of ${summary.core_points})`);
    // Blue and red pixels on the canvas (the cool-warm map), not only the background.
    const coloured = await owner.evaluate(() => {
      const canvas = document.getElementById('view');
      const probe = document.createElement('canvas');
      probe.width = canvas.width;
      probe.height = canvas.height;
      const context = probe.getContext('2d');
      context.drawImage(canvas, 0, 0);
      const { data: pixels } = context.getImageData(0, 0, probe.width, probe.height);
      let red = 0, blue = 0;
      for (let i = 0; i < pixels.length; i += 4) {
        if (pixels[i] > pixels[i + 2] + 60) red += 1;
        if (pixels[i + 2] > pixels[i] + 60) blue += 1;
      }
      return { red, blue };
    });
    check(coloured.red > 50 && coloured.blue > 50, `the deviation map is drawn in its colours (${coloured.red} red, ${coloured.blue} blue pixels)`);
    const legend = await owner.evaluate(() => document.getElementById('legend-high').textContent);
    check(/^\+[0-9.]+ (mm|m)$/.test(legend), `the legend gives the colour range (${legend})`);
    if (screenshots) {
      await owner.evaluate(() => window.scrollTo(0, 0)); // The form's click scrolled the panel.
      await sleep(300);
      await owner.screenshot({ path: join(screenshots, 'screenshot-viewer-deviation.png') });
    }
  }
  check(ownerErrors.length === 0, `no errors in the owner's viewer (${ownerErrors.join(' | ')})`);
} finally {
  await browser.close();
  if (hub) await stopHub();
}
const secrets = [...codes, alice];
check(!secrets.some((secret) => hubLog.includes(secret)), `no token or join code in the hub's log (${hubLog.split('\n').length} lines)`);
writeFileSync(join(work, 'hub.log'), hubLog);
if (failures.length) {
  console.log(`${failures.length} check(s) failed`);
  process.exit(1);
}
console.log('all checks passed');
