// The hub's /api/v1 from a page: JSON requests with the bearer token, join links read from
// the URL fragment (never sent to the server), and tokens remembered on this device.

export class ApiError extends Error {
  constructor(status, message) {
    super(message);
    this.status = status;
  }
}

const ACCOUNT_KEY = 'piazza.token';
const jobKey = (job) => `piazza.token.job.${job}`;

export function storedToken(job) {
  return (job && localStorage.getItem(jobKey(job))) || localStorage.getItem(ACCOUNT_KEY) || '';
}

// Forgets the token the hub refused (the job's own, else the account's).
export function forgetToken(job) {
  if (job && localStorage.getItem(jobKey(job))) localStorage.removeItem(jobKey(job));
  else localStorage.removeItem(ACCOUNT_KEY);
}

// The token for a job only: its own link token, or the account's (never another job's).
export function tokenForJob(job) {
  return localStorage.getItem(jobKey(job)) || localStorage.getItem(ACCOUNT_KEY) || '';
}

export async function api(path, { method = 'GET', body, token, raw = false } = {}) {
  const headers = {};
  if (token) headers.Authorization = `Bearer ${token}`;
  let payload = body;
  if (body && !(body instanceof FormData) && !(body instanceof Blob)) {
    headers['Content-Type'] = 'application/json';
    payload = JSON.stringify(body);
  }
  const response = await fetch(`/api/v1${path}`, { method, headers, body: payload, cache: 'no-store' });
  if (raw && response.ok) return response;
  const text = await response.text();
  let answer = {};
  try {
    answer = text ? JSON.parse(text) : {};
  } catch {
    answer = { error: text };
  }
  if (!response.ok) throw new ApiError(response.status, answer.error || response.statusText);
  return answer;
}

export async function login(name, password) {
  const answer = await api('/login', { method: 'POST', body: { name, password } });
  localStorage.setItem(ACCOUNT_KEY, answer.token);
  return answer.token;
}

// A join code in the fragment (#code=...) becomes a token scoped to its job; the fragment is
// then removed from the address bar and history (also when the hub refused the code; kept
// when the hub could not be reached, to try again).
export async function joinFromFragment() {
  const fragment = new URLSearchParams(location.hash.slice(1));
  const code = fragment.get('code');
  if (!code) return null;
  const clear = () => history.replaceState(null, '', location.pathname + location.search);
  let answer;
  try {
    answer = await api('/join', { method: 'POST', body: { code } });
  } catch (error) {
    if (error instanceof ApiError) clear();
    throw error;
  }
  localStorage.setItem(jobKey(answer.job.id), answer.token);
  clear();
  return answer;
}

export function fragmentValue(name) {
  return new URLSearchParams(location.hash.slice(1)).get(name);
}

// A small log-in form inside `container`; resolves with the token.
export function askLogin(container, message = '') {
  return new Promise((resolve) => {
    container.hidden = false;
    container.replaceChildren();
    const form = document.createElement('form');
    form.className = 'login';
    form.innerHTML = `<h2>Log in to the hub</h2><p class="error"></p>
      <label>User <input name="name" autocomplete="username" required></label>
      <label>Password <input name="password" type="password" autocomplete="current-password" required></label>
      <button type="submit">Log in</button>
      <button type="button" class="register">New account</button>`;
    form.querySelector('.error').textContent = message;
    const finish = async (register) => {
      const data = new FormData(form);
      try {
        // A new account where the hub's registration is open (403 with its reason otherwise).
        if (register) await api('/users', { method: 'POST', body: { name: data.get('name'), password: data.get('password'), email: '' } });
        const token = await login(data.get('name'), data.get('password'));
        container.hidden = true;
        resolve(token);
      } catch (error) {
        form.querySelector('.error').textContent = error.message;
      }
    };
    form.addEventListener('submit', (event) => {
      event.preventDefault();
      finish(false);
    });
    form.querySelector('.register').addEventListener('click', () => {
      if (form.reportValidity()) finish(true);
    });
    container.append(form);
  });
}

// Saves a download that needs the token (an <a href> cannot send it).
export async function download(path, token, filename) {
  const response = await api(path, { token, raw: true });
  const url = URL.createObjectURL(await response.blob());
  const link = document.createElement('a');
  link.href = url;
  link.download = filename;
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

export function eventSocket(job, token, onEvent) {
  const scheme = location.protocol === 'https:' ? 'wss' : 'ws';
  let socket = null;
  let closed = false;
  const open = () => {
    if (closed) return;
    socket = new WebSocket(`${scheme}://${location.host}/api/v1/jobs/${job}/events?token=${encodeURIComponent(token)}`);
    socket.onmessage = (message) => {
      try {
        onEvent(JSON.parse(message.data));
      } catch {
        /* A malformed event is ignored; the model endpoint tells the truth. */
      }
    };
    socket.onclose = () => setTimeout(open, 2000);
  };
  open();
  return { close: () => { closed = true; socket?.close(); } };
}
