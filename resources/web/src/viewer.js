// The viewer (/ and /jobs/{id}): the user's jobs, and for one job the live sparse model with
// every device's cameras, the dense cloud and the deviation map from a survey when there are,
// downloads and sharing. Also
// /invite#code=CODE: log in, accept the invitation, open the job.
import { api, ApiError, askLogin, download, eventSocket, forgetToken, fragmentValue, joinFromFragment, storedToken } from './api.js';
import { ModelCopy } from './model.js';
import { ModelView, deviationRange } from './view3d.js';

const $ = (id) => document.getElementById(id);
const jobMatch = location.pathname.match(/^\/jobs\/(\d+)$/);
let job = jobMatch ? Number(jobMatch[1]) : 0;
let token = '';
let me = null;
let model = null;
let view = null;
let denseVersion = -1;
let deviationMap = null; // The last GET /inspection/map answer shown.
let deviationStamp = ''; // Which finished inspection it is (its result's time and version).
let versions = [];
let pinned = null; // The kept version shown instead of the live model, if any.
let lastVersionList = 0;

async function authenticate() {
  const inviteCode = location.pathname === '/invite' ? fragmentValue('code') : null;
  if (inviteCode) history.replaceState(null, '', '/invite');
  else {
    const joined = await joinFromFragment().catch((error) => {
      if (error instanceof ApiError && error.status === 401) throw new Error('This link is unknown, has expired or was revoked.');
      throw error;
    });
    if (joined) job = joined.job.id;
  }
  for (;;) {
    token = storedToken(job) || (await askLogin($('login'), inviteCode ? 'Log in to accept the invitation.' : ''));
    try {
      me = await api('/me', { token });
      break;
    } catch (error) {
      if (!(error instanceof ApiError) || error.status !== 401) throw error;
      forgetToken(job);
    }
  }
  $('who').textContent = me.job ? `${me.name} (link)` : me.name;
  $('who').className = 'pill ok';
  if (inviteCode) {
    const accepted = await api(`/invitations/${encodeURIComponent(inviteCode)}/accept`, { method: 'POST', token });
    location.replace(`/jobs/${accepted.id}`);
    return false;
  }
  return true;
}

async function listJobs() {
  const { jobs } = await api('/jobs', { token });
  $('jobs').replaceChildren(...jobs.map((j) => {
    const item = document.createElement('li');
    const link = document.createElement('a');
    link.href = `/jobs/${j.id}`;
    link.textContent = `${j.name}${j.id === job ? ' (open)' : ''}`;
    item.append(link, document.createTextNode(` ${j.role}`));
    return item;
  }));
  return jobs;
}

async function listVersions() {
  versions = (await api(`/jobs/${job}/versions`, { token })).versions;
  const slider = $('version-slider');
  slider.max = String(Math.max(0, versions.length - 1));
  slider.disabled = versions.length === 0;
  if (!pinned) slider.value = slider.max;
}

async function showVersion(index) {
  const info = versions[index];
  if (!info) return;
  const answer = await api(`/jobs/${job}/versions/${info.version}?max_points=50000`, { token });
  pinned = new ModelCopy(job, token);
  pinned.apply(answer);
  view.setModel(pinned);
  $('version-info').textContent =
    `version ${info.version} (${new Date(info.saved * 1000).toLocaleString()}): ${info.cameras} cameras, ${info.points} points`;
  for (const id of ['version-live', 'version-ply', 'version-json']) $(id).disabled = false;
}

function showLive() {
  pinned = null;
  $('version-info').textContent = 'live';
  for (const id of ['version-live', 'version-ply', 'version-json']) $(id).disabled = true;
  view.setModel(model);
  listVersions();
}

async function refresh() {
  try {
    if ((await model.poll()) && !pinned) {
      view.setModel(model);
      $('model-info').textContent =
        `version ${model.version}: ${model.cameras.size} cameras, ${model.info.num_points} points, ${Object.keys(model.devices).length} device(s), ${model.info.models} model(s)`;
    }
    const dense = await api(`/jobs/${job}/dense/status`, { token });
    $('dense-info').textContent = dense.has_cloud
      ? `dense cloud of version ${dense.version}: ${dense.points} points${dense.running ? ' (a new one is being computed)' : ''}`
      : dense.running ? `densifying: ${dense.stage} ${dense.done}/${dense.total}` : 'no dense cloud yet';
    if ($('show-dense').checked && dense.has_cloud && dense.version !== denseVersion) {
      const response = await api(`/jobs/${job}/dense`, { token, raw: true });
      await view.loadDense(await response.arrayBuffer());
      denseVersion = dense.version;
    }
    if (view.dense) view.dense.visible = $('show-dense').checked;
    await refreshDeviation();
    view.render();
  } catch (error) {
    $('error').textContent = error.message;
  }
}

function formatLength(value) {
  return Math.abs(value) < 0.1 ? `${(value * 1000).toPrecision(3)} mm` : `${value.toPrecision(3)} m`;
}

function drawDeviation() {
  if (!deviationMap) return;
  const range = deviationRange(deviationMap.distance);
  view.showDeviation(deviationMap, { significantOnly: $('significant-only').checked, range });
  $('legend-low').textContent = `-${formatLength(range)}`;
  $('legend-high').textContent = `+${formatLength(range)}`;
  $('deviation-legend').hidden = false;
}

async function refreshDeviation() {
  const status = await api(`/jobs/${job}/inspection/status`, { token });
  const result = status.result;
  let text = status.survey ? `survey ${status.survey}` : 'no survey yet';
  if (status.running) text += `; comparing: ${status.stage} ${status.done}/${status.total}`;
  if (result) {
    const s = result.summary;
    text += `; deviation map of version ${result.version} (${result.source} cloud): ${s.valid} of ${s.core_points} core points, median ${formatLength(s.median ?? 0)}, ${s.significant} significant; fit RMS ${formatLength(result.alignment.rms)}, scale ${result.alignment.survey_from_model.scale.toPrecision(6)}`;
  }
  if (status.error) text += `; last run: ${status.error}`;
  $('inspection-info').textContent = text;
  $('deviation-ply').disabled = !result;
  const stamp = result ? `${result.version}/${result.seconds}/${result.survey}` : '';
  if ($('show-deviation').checked && result && stamp !== deviationStamp) {
    deviationMap = await api(`/jobs/${job}/inspection/map`, { token });
    deviationStamp = stamp;
    drawDeviation();
  }
  if (view.deviation) view.deviation.visible = $('show-deviation').checked;
  $('deviation-legend').hidden = !(view.deviation && $('show-deviation').checked);
}

// Pairs typed as lines of six numbers (the job's cloud x y z, the survey's X Y Z).
function parsePairs(text) {
  const pairs = [];
  for (const line of text.split('\n')) {
    if (!line.trim()) continue;
    const values = line.trim().split(/[\s,;]+/).map(Number);
    if (values.length !== 6 || values.some((v) => !Number.isFinite(v))) throw new Error(`not a point pair: "${line}"`);
    pairs.push(values);
  }
  return pairs;
}

async function inspect() {
  const pairs = parsePairs($('survey-pairs').value); // A typo refuses before any upload.
  const file = $('survey-file').files[0];
  if (file) {
    $('inspection-info').textContent = `uploading ${file.name}...`;
    await api(`/jobs/${job}/survey?name=${encodeURIComponent(file.name)}`, { method: 'POST', token, body: file });
  }
  const body = { source: $('inspection-source').value };
  if (pairs.length) body.pairs = pairs;
  await api(`/jobs/${job}/inspection`, { method: 'POST', token, body });
  $('show-deviation').checked = true;
  await refreshDeviation();
}

async function openJob(jobs) {
  const record = jobs.find((j) => j.id === job);
  if (!record) throw new Error(`Job ${job} is not shared with you.`);
  $('title').textContent = record.name;
  document.title = `Piazza: ${record.name}`;
  $('job-panel').hidden = false;
  $('owner-tools').hidden = record.role !== 'owner' || Boolean(me.job);
  model = new ModelCopy(job, token);
  view = new ModelView($('view'));
  for (const button of document.querySelectorAll('[data-format]')) {
    button.onclick = () => {
      const format = button.dataset.format;
      const extension = format.endsWith('ply') ? 'ply' : 'tar';
      download(`/jobs/${job}/export?format=${format}`, token, `${record.name}-${format}.${extension}`)
        .catch((error) => { $('error').textContent = error.message; });
    };
  }
  $('show-dense').onchange = refresh;
  $('show-deviation').onchange = refresh;
  $('significant-only').onchange = () => {
    if (!$('show-deviation').checked) return;
    drawDeviation();
    view.render();
  };
  $('inspection-tools').hidden = me.kind === 'view';
  $('inspect').onclick = () => inspect().catch((error) => { $('error').textContent = error.message; });
  $('deviation-ply').onclick = () => download(`/jobs/${job}/inspection`, token, `${record.name}-deviation.ply`)
    .catch((error) => { $('error').textContent = error.message; });
  $('version-slider').oninput = () => showVersion(Number($('version-slider').value)).catch((error) => { $('error').textContent = error.message; });
  $('version-live').onclick = showLive;
  $('version-ply').onclick = () => {
    const info = versions[Number($('version-slider').value)];
    download(`/jobs/${job}/versions/${info.version}/ply`, token, `${record.name}-v${info.version}.ply`);
  };
  $('version-json').onclick = () => {
    const info = versions[Number($('version-slider').value)];
    download(`/jobs/${job}/versions/${info.version}`, token, `${record.name}-v${info.version}.json`);
  };
  $('invite-form').onsubmit = async (event) => {
    event.preventDefault();
    try {
      const answer = await api(`/jobs/${job}/invitations`, { method: 'POST', token, body: { email: event.target.email.value } });
      const link = answer.link.startsWith('/') ? location.origin + answer.link : answer.link;
      $('share-result').textContent = answer.mailed ? 'Invitation mailed.' : `Not mailed${answer.mail_error ? ` (${answer.mail_error})` : ''}: pass on ${link}`;
    } catch (error) {
      $('share-result').textContent = error.message;
    }
  };
  $('capture-link').onclick = async () => {
    const answer = await api(`/jobs/${job}/links`, { method: 'POST', token, body: { kind: 'capture', expires_hours: 24 } });
    $('share-result').textContent = `Capture link (24 h): ${location.origin}${answer.path}`;
  };
  eventSocket(job, token, (event) => {
    if (['model_updated', 'dense_finished', 'inspection_finished', 'inspection_failed'].includes(event.type)) refresh();
    // The list changes every ten frames or so: asked for at most every 10 s.
    if (event.type === 'model_updated' && !pinned && Date.now() - lastVersionList > 10000) {
      lastVersionList = Date.now();
      listVersions();
    }
  });
  setInterval(refresh, 5000);
  await listVersions();
  await refresh();
}

async function main() {
  if (!(await authenticate())) return;
  $('layout').hidden = false;
  const jobs = await listJobs();
  if (job) await openJob(jobs);
}

window.piazzaViewer = {
  summary: () => model?.summary(),
  counts: () => view?.counts,
  deviation: () => (deviationMap ? { stamp: deviationStamp, points: deviationMap.distance.length } : null),
  versions: () => versions,
  showVersion: async (index) => { await showVersion(index); return pinned.summary(); },
  showLive,
};

main().catch((error) => { $('error').textContent = error.message; });
