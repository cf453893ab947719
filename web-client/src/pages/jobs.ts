// Jobs: start any kind with a JSON params editor, list, live progress, cancel.
import type { Job, JobKind, Session, Tracker } from '../api/types';
import { JOB_KINDS } from '../api/types';
import { api } from '../api/client';
import type { Route } from '../router';
import { go, href } from '../router';
import { defaultParams, KIND_HELP, type JobContext } from '../lib/jobs';
import { isFinal } from '../lib/sse';
import { add, clearFormErrors, empty, errorBox, field, h, progressBar, showFormError, when } from '../ui/dom';
import { watchJob } from './watch';

export async function renderJobs(root: HTMLElement, route: Route): Promise<() => void> {
  const stops = new Map<number, () => void>();
  const cleanup = () => stops.forEach((s) => s());
  if (route.args[0]) {
    go('results', [route.args[0]]);
    return cleanup;
  }
  const ctx = await context(route);
  const initialKind = (JOB_KINDS as readonly string[]).includes(route.query.get('kind') ?? '') ? (route.query.get('kind') as JobKind) : 'pivot_calibration';
  const listBody = h('tbody', {});
  const list = h('table', { 'data-testid': 'job-list' }, h('thead', {}, h('tr', {}, ['id', 'kind', 'status', 'progress', 'stage', 'created', ''].map((x) => h('th', {}, x)))), listBody);
  const filter = h(
    'select',
    { 'data-testid': 'job-filter', onchange: () => void load() },
    h('option', { value: '' }, 'all statuses'),
    ['queued', 'running', 'succeeded', 'failed', 'cancelled'].map((s) => h('option', { value: s }, s)),
  );
  const kindFilter = h(
    'select',
    { 'data-testid': 'job-kind-filter', onchange: () => void load() },
    h('option', { value: '' }, 'all kinds'),
    JOB_KINDS.map((k) => h('option', { value: k }, k)),
  );
  const listBox = h('div', {}, list);
  add(
    root,
    h('h2', {}, 'Jobs'),
    h(
      'div',
      { class: 'columns' },
      h('section', { class: 'card' }, h('h3', {}, 'Start a job'), startForm(initialKind, ctx, (job) => addRow(job, true))),
      h('section', { class: 'card grow' }, h('h3', {}, 'Jobs ', filter, ' ', kindFilter), listBox),
    ),
  );

  const rows = new Map<number, HTMLTableRowElement>();
  function addRow(job: Job, first = false): void {
    const tr = h('tr', { 'data-testid': `job-${job.id}`, 'data-status': job.status });
    rows.set(job.id, tr);
    if (first) listBody.prepend(tr);
    else listBody.append(tr);
    list.querySelector('.empty')?.remove();
    fillRow(tr, job);
    if (!isFinal(job.status) && !stops.has(job.id)) stops.set(job.id, watchJob(job, (j) => fillRow(tr, j)));
  }
  function fillRow(tr: HTMLTableRowElement, job: Job): void {
    tr.dataset.status = job.status;
    const cancel = h('button', { type: 'button', 'data-testid': `cancel-${job.id}`, onclick: async () => {
      try {
        fillRow(tr, await api.post<Job>(`/jobs/${job.id}/cancel`));
      } catch (e) {
        tr.lastElementChild?.append(errorBox(e));
      }
    } }, 'Cancel');
    tr.replaceChildren(
      h('td', {}, h('a', { href: href('results', [job.id]) }, `#${job.id}`)),
      h('td', {}, job.kind),
      h('td', {}, h('span', { class: `status ${job.status}`, 'data-testid': `status-${job.id}` }, job.status)),
      h('td', {}, progressBar(job.status === 'succeeded' ? 1 : job.progress ?? 0)),
      h('td', {}, job.error ? h('span', { class: 'error', title: job.error.detail }, `${job.error.title}: ${job.error.detail}`) : (job.stage ?? '')),
      h('td', {}, when(job.created_at)),
      h('td', {}, isFinal(job.status) ? (job.status === 'succeeded' ? h('a', { class: 'button', href: href('results', [job.id]), 'data-testid': `result-${job.id}` }, 'Result') : '') : cancel),
    );
  }
  async function load(): Promise<void> {
    cleanup();
    stops.clear();
    rows.clear();
    listBody.replaceChildren();
    try {
      const params = new URLSearchParams();
      if (filter.value) params.set('status', filter.value);
      if (kindFilter.value) params.set('kind', kindFilter.value);
      const q = [...params].length ? `?${params}` : '';
      const arr = await api.list<Job>(`/jobs${q}`, true);
      arr.sort((a, b) => b.id - a.id).forEach((j) => addRow(j));
      if (!arr.length) listBody.append(h('tr', { class: 'empty' }, h('td', { colspan: 7 }, empty('No jobs yet.', 'jobs-empty'))));
    } catch (e) {
      listBody.append(h('tr', {}, h('td', { colspan: 7 }, errorBox(e))));
    }
  }
  await load();
  return cleanup;
}

/** What to prefill with: the query (from a link), else the newest tracker and session. */
async function context(route: Route): Promise<JobContext> {
  const q = route.query;
  const ctx: JobContext = {};
  if (q.get('session')) ctx.session = Number(q.get('session'));
  if (q.get('tracker')) ctx.tracker = q.get('tracker')!;
  if (q.get('tool')) ctx.tool = q.get('tool')!;
  try {
    if (!ctx.tracker || !ctx.session) {
      const trackers = await api.list<Tracker>('/trackers');
      const tracker = ctx.tracker ?? trackers[trackers.length - 1]?.name;
      if (tracker) {
        ctx.tracker = tracker;
        if (!ctx.session) {
          const sessions = await api.list<Session>(`/trackers/${encodeURIComponent(tracker)}/sessions`, true);
          const newest = sessions.slice().sort((a, b) => b.id - a.id)[0];
          if (newest) ctx.session = newest.id;
        }
      }
    }
  } catch {
    /* prefill what we can */
  }
  return ctx;
}

function startForm(initial: JobKind, ctx: JobContext, onStarted: (job: Job) => void): HTMLFormElement {
  const kind = h('select', { 'data-testid': 'job-kind' }, JOB_KINDS.map((k) => h('option', { value: k, selected: k === initial }, k)));
  const help = h('p', { class: 'hint' });
  const params = h('textarea', { rows: 16, spellcheck: 'false', class: 'code', 'data-testid': 'job-params' });
  const fill = () => {
    const k = kind.value as JobKind;
    params.value = JSON.stringify(defaultParams(k, ctx), null, 2);
    help.textContent = KIND_HELP[k];
  };
  kind.addEventListener('change', fill);
  fill();
  const form = h(
    'form',
    { 'data-testid': 'job-form' },
    field('Kind', 'kind', kind),
    help,
    field('Parameters (JSON)', 'params', params),
    h('div', { class: 'form-error', 'data-form-error': '', role: 'alert' }),
    h('button', { type: 'submit', 'data-testid': 'job-start' }, 'Start job'),
  );
  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    clearFormErrors(form);
    let p: unknown;
    try {
      p = JSON.parse(params.value);
    } catch (e) {
      form.querySelector('[data-field-error="params"]')!.textContent = `Not JSON: ${(e as Error).message}`;
      return;
    }
    try {
      onStarted(await api.post<Job>('/jobs', { kind: kind.value, params: p }));
    } catch (e) {
      // `params.session`, `session`, … all belong to the editor.
      showFormError(form, e, ['kind', 'params'], {}, 'params');
    }
  });
  return form;
}

