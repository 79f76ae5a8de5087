// Selected frames wait in IndexedDB until the hub has stored them: a lost connection, a hub
// restart or a page reload loses none. Each frame keeps the id it was given when selected, so
// a retry after a lost answer is recognised by the hub (200 "duplicate") and stored once.
import { api, ApiError } from './api.js';

const DB_NAME = 'piazza-capture';

function request(r) {
  return new Promise((resolve, reject) => {
    r.onsuccess = () => resolve(r.result);
    r.onerror = () => reject(r.error);
  });
}

export async function openQueueDb() {
  const open = indexedDB.open(DB_NAME, 1);
  open.onupgradeneeded = () => {
    open.result.createObjectStore('frames', { keyPath: 'frame_id' });
    open.result.createObjectStore('done', { keyPath: 'frame_id' });
  };
  return request(open);
}

export class UploadQueue {
  constructor(db, tokenFor, onChange) {
    this.db = db;
    this.tokenFor = tokenFor; // job -> token ('' when there is none for that job)
    this.needsLogin = new Set(); // Jobs whose token the hub refused.
    this.onChange = onChange;
    this.running = false;
    this.backoff = 0;
    this.lastError = '';
    this.uploaded = 0;
    this.duplicates = 0;
  }

  store(name, mode = 'readonly') {
    return this.db.transaction(name, mode).objectStore(name);
  }

  // Persists the frame; resolves once IndexedDB has it.
  async add(entry) {
    await new Promise((resolve, reject) => {
      const tx = this.db.transaction('frames', 'readwrite');
      tx.objectStore('frames').put({ ...entry, state: 'queued', attempts: 0, added: Date.now() });
      tx.oncomplete = resolve;
      tx.onerror = () => reject(tx.error);
    });
    this.onChange?.();
    this.kick();
  }

  async all(name = 'frames') {
    return request(this.store(name).getAll());
  }

  async pending() {
    return (await this.all()).filter((f) => f.state === 'queued').sort((a, b) => a.added - b.added);
  }

  kick() {
    if (this.running) return;
    this.running = true;
    this.loop().finally(() => {
      this.running = false;
    });
  }

  async loop() {
    for (;;) {
      // Frames of a job whose token was refused wait for a new log-in; the others go on.
      const next = (await this.pending()).find((f) => !this.needsLogin.has(f.job) && this.tokenFor(f.job));
      if (!next) return;
      try {
        await this.upload(next);
        this.backoff = 0;
        this.lastError = '';
      } catch (error) {
        if (error instanceof ApiError && error.status === 401) {
          this.needsLogin.add(next.job);
          this.lastError = `log in again to send the frames of job ${next.job}`;
          this.onChange?.();
          continue;
        }
        if (error instanceof ApiError && error.status >= 400 && error.status < 500 &&
            ![408, 429].includes(error.status)) {
          // The hub refused this frame for good (e.g. its session ended): kept, marked.
          await this.mark(next, 'failed', error.message);
          continue;
        }
        this.lastError = error.message || String(error);
        this.backoff = Math.min(10000, Math.max(500, this.backoff * 2));
        this.onChange?.();
        await new Promise((resolve) => setTimeout(resolve, this.backoff));
      }
    }
  }

  async upload(entry) {
    const form = new FormData();
    form.append('metadata', new Blob([JSON.stringify(entry.metadata)], { type: 'application/json' }));
    form.append('image', entry.blob, `${entry.frame_id}.jpg`);
    const answer = await api(`/jobs/${entry.job}/frames`, { method: 'POST', body: form, token: this.tokenFor(entry.job) });
    if (answer.duplicate) ++this.duplicates;
    ++this.uploaded;
    await new Promise((resolve, reject) => {
      const tx = this.db.transaction(['frames', 'done'], 'readwrite');
      tx.objectStore('frames').delete(entry.frame_id);
      tx.objectStore('done').put({
        frame_id: entry.frame_id, job: entry.job, id: answer.id, session: entry.session,
        accelerometer: entry.metadata.accelerometer?.length || 0,
      });
      tx.oncomplete = resolve;
      tx.onerror = () => reject(tx.error);
    });
    this.onChange?.();
  }

  async mark(entry, state, error) {
    await request(this.store('frames', 'readwrite').put({ ...entry, state, error }));
    this.onChange?.();
  }
}
