// Jobs: start any kind with a JSON params editor (for pivot_calibration also
// form controls for the method, its settings and the predicted-error
// Monte-Carlo, for spin_calibration for where the tip comes from, written
// into the JSON), list, live progress, cancel.
import type { JobKind, Job, PivotMethod, Session, Tracker } from '../api/types';
import { JOB_KINDS } from '../api/types';
import { api } from '../api/client';
import type { Route } from '../router';
import { go, href } from '../router';
import {
  applyPivotOptions,
  applySpinOptions,
  defaultParams,
  ITERATIVE_DEFAULTS,
  KIND_HELP,
  PIVOT_METHOD_HELP,
  PIVOT_METHODS,
  RANSAC_DEFAULTS,
  orderPivotJobs,
  readPivotOptions,
  readSpinOptions,
  SPIN_TIP_SOURCE_LABEL,
  SPIN_TIP_SOURCES,
  type JobContext,
  type PivotOptions,
  type SpinOptions,
  type SpinTipSource,
} from '../lib/jobs';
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
  const pivot = pivotOptionsForm(params);
  const spin = spinOptionsForm(params);
  const fill = () => {
    const k = kind.value as JobKind;
    params.value = JSON.stringify(defaultParams(k, ctx), null, 2);
    help.textContent = KIND_HELP[k] ?? '';
    pivot.box.hidden = k !== 'pivot_calibration';
    spin.box.hidden = k !== 'spin_calibration';
    pivot.sync();
    spin.sync();
    if (k === 'spin_calibration') void spin.load();
  };
  kind.addEventListener('change', fill);
  params.addEventListener('input', () => {
    pivot.sync();
    spin.sync();
  });
  fill();
  const form = h(
    'form',
    { 'data-testid': 'job-form' },
    field('Kind', 'kind', kind),
    help,
    pivot.box,
    spin.box,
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
      // `params.ransac.threshold_mm` → the RANSAC settings, `params.session`, … → the editor.
      const fields = kind.value === 'pivot_calibration' ? ['kind', ...PIVOT_FIELDS] : kind.value === 'spin_calibration' ? ['kind', ...SPIN_FIELDS] : ['kind'];
      showFormError(form, e, fields, {}, 'params');
    }
  });
  return form;
}

/** The pivot form's error slots: `params.<name>…` errors of the server land there. */
const PIVOT_FIELDS = ['method', 'ransac', 'iterative', 'predict_samples', 'predict_seed'];
/** The spin form's error slots. */
const SPIN_FIELDS = ['tip', 'pivot_job'];

/** The params editor's JSON as an object, or null when it is not one. */
function parseParams(params: HTMLTextAreaElement): Record<string, unknown> | null {
  try {
    const v = JSON.parse(params.value) as unknown;
    return v && typeof v === 'object' && !Array.isArray(v) ? (v as Record<string, unknown>) : null;
  } catch {
    return null;
  }
}

/**
 * The spin_calibration tip as form controls over the JSON editor: none, a
 * succeeded pivot_calibration job (whose result's tip the server uses), or
 * three numbers. Only one of `pivot_job` and `tip` is written. `load` fetches
 * the pivot jobs to offer; `sync` reads the editor back into the controls.
 */
function spinOptionsForm(params: HTMLTextAreaElement): { box: HTMLElement; sync: () => void; load: () => Promise<void> } {
  const source = h('select', { 'data-testid': 'spin-tip-source' }, SPIN_TIP_SOURCES.map((s) => h('option', { value: s }, SPIN_TIP_SOURCE_LABEL[s])));
  const job = h('select', { 'data-testid': 'spin-pivot-job' });
  const jobNote = h('small', { class: 'hint', 'data-testid': 'spin-pivot-job-note' });
  const coord = (axis: string) => h('input', { type: 'number', step: 'any', 'data-testid': `spin-tip-${axis}`, 'aria-label': `tip ${axis} (mm)` });
  const tip = [coord('x'), coord('y'), coord('z')] as const;
  const slot = (name: string) => h('div', { class: 'field-error', 'data-field-error': name, role: 'alert' });
  const jobBox = h('div', { 'data-testid': 'spin-pivot-job-box' }, h('label', { class: 'inline' }, 'pivot calibration job ', job), ' ', jobNote, slot('pivot_job'));
  const tipBox = h(
    'div',
    { 'data-testid': 'spin-tip-box' },
    h('label', { class: 'inline' }, 'x ', tip[0]),
    ' ',
    h('label', { class: 'inline' }, 'y ', tip[1]),
    ' ',
    h('label', { class: 'inline' }, 'z ', tip[2]),
    ' mm',
    slot('tip'),
  );
  const box = h(
    'fieldset',
    { class: 'spin-options', 'data-testid': 'spin-options' },
    h('legend', {}, 'Spin calibration: the tip'),
    field('Tip', 'tip_source', source, 'With a tip the axis points from the tip towards the tool origin, and the result holds the tip frame and the tool to store.'),
    jobBox,
    tipBox,
  );
  /** The pivot jobs offered, as loaded. */
  let jobs: Job[] = [];
  let session: unknown;
  const option = (j: Pick<Job, 'id' | 'params' | 'finished_at'>, known = true) =>
    h(
      'option',
      { value: j.id },
      known
        ? `#${j.id}: session ${j.params.session ?? '?'}${j.params.method ? `, ${j.params.method}` : ''}${j.finished_at ? `, ${j.finished_at.slice(0, 16).replace('T', ' ')}` : ''}`
        : `#${j.id} (not a succeeded pivot calibration here)`,
    );
  /** The options: the loaded jobs, and the editor's pivot_job if it is not among them. */
  const fillJobs = (wanted: number | null) => {
    const ordered = orderPivotJobs(jobs, session);
    const extra = wanted != null && !ordered.some((j) => j.id === wanted) ? [option({ id: wanted, params: {}, finished_at: null }, false)] : [];
    job.replaceChildren(...extra, ...ordered.map((j) => option(j)));
    if (wanted != null) job.value = String(wanted);
    jobNote.textContent = ordered.length ? '' : 'No succeeded pivot_calibration job yet: run one first, or give the tip.';
  };
  const show = (s: SpinTipSource) => {
    jobBox.hidden = s !== 'pivot_job';
    tipBox.hidden = s !== 'tip';
  };
  const num = (el: HTMLInputElement) => (el.value.trim() === '' || !Number.isFinite(el.valueAsNumber) ? 0 : el.valueAsNumber);
  /** Controls → the editor's JSON. */
  const write = () => {
    const p = parseParams(params);
    const errorSlot = params.closest('form')?.querySelector('[data-field-error="params"]');
    if (!p) {
      if (errorSlot) errorSlot.textContent = 'The parameters are not a JSON object: fix them to apply the options.';
      return;
    }
    if (errorSlot) errorSlot.textContent = '';
    const s = source.value as SpinTipSource;
    show(s);
    if (s === 'pivot_job' && !job.value && jobs.length) job.value = String(orderPivotJobs(jobs, p.session)[0].id);
    const o: SpinOptions = { source: s, pivot_job: job.value ? Number(job.value) : null, tip: [num(tip[0]), num(tip[1]), num(tip[2])] };
    params.value = JSON.stringify(applySpinOptions(p, o), null, 2);
  };
  /** The editor's JSON → controls (when it parses). */
  const sync = () => {
    const p = parseParams(params);
    if (!p) return;
    const o = readSpinOptions(p);
    session = p.session;
    source.value = o.source;
    fillJobs(o.pivot_job);
    if (o.source === 'tip') o.tip.forEach((v, i) => (tip[i].value = String(v)));
    show(o.source);
  };
  const load = async () => {
    jobNote.textContent = 'loading the pivot calibration jobs…';
    try {
      const all = await api.list<Job>('/jobs?kind=pivot_calibration&status=succeeded', true);
      jobs = all.filter((j) => j.kind === 'pivot_calibration' && j.status === 'succeeded');
    } catch (e) {
      jobs = [];
      jobNote.replaceChildren(errorBox(e));
      return;
    }
    const p = parseParams(params);
    fillJobs(p ? readSpinOptions(p).pivot_job : null);
  };
  for (const el of [source, job, ...tip]) el.addEventListener('change', write);
  return { box, sync, load };
}

/**
 * The pivot_calibration options as form controls over the JSON editor: the
 * method, its settings (only the chosen method's are written), and the
 * Monte-Carlo samples of the predicted error. Every change rewrites the
 * editor's JSON; `sync` reads the editor back into the controls.
 */
function pivotOptionsForm(params: HTMLTextAreaElement): { box: HTMLElement; sync: () => void } {
  const method = h('select', { 'data-testid': 'pivot-method' }, PIVOT_METHODS.map((m) => h('option', { value: m }, m)));
  const methodHelp = h('small', { class: 'hint' });
  const numInput = (testid: string, attrs: Record<string, unknown>) => h('input', { type: 'number', 'data-testid': testid, ...attrs });
  const r = {
    iterations: numInput('ransac-iterations', { min: 1, step: 1 }),
    threshold_mm: numInput('ransac-threshold', { min: 0, step: 'any' }),
    consensus: numInput('ransac-consensus', { min: 0, max: 1, step: 'any' }),
    seed: numInput('ransac-seed', { min: 0, step: 1 }),
    early_exit: h('input', { type: 'checkbox', 'data-testid': 'ransac-early-exit' }),
  };
  const it = {
    k_sigma: numInput('iterative-k-sigma', { min: 0, step: 'any' }),
    max_iterations: numInput('iterative-max-iterations', { min: 1, step: 1 }),
  };
  const samples = numInput('predict-samples', { min: 1, step: 1, placeholder: 'none' });
  const seed = numInput('predict-seed', { step: 1, placeholder: 'server default' });
  const sub = (label: string, control: HTMLElement) => h('label', { class: 'inline' }, label, ' ', control);
  const slot = (name: string) => h('div', { class: 'field-error', 'data-field-error': name, role: 'alert' });
  const ransacBox = h(
    'fieldset',
    { name: 'ransac', 'data-testid': 'pivot-ransac' },
    h('legend', {}, 'RANSAC settings'),
    sub('models tried', r.iterations),
    sub('inlier threshold (mm)', r.threshold_mm),
    sub('consensus (inlier fraction)', r.consensus),
    sub('seed', r.seed),
    sub('stop at the first consensus', r.early_exit),
    slot('ransac'),
  );
  const iterativeBox = h(
    'fieldset',
    { name: 'iterative', 'data-testid': 'pivot-iterative' },
    h('legend', {}, 'Iterative rejection settings'),
    sub('k (σ)', it.k_sigma),
    sub('at most solves', it.max_iterations),
    slot('iterative'),
  );
  const box = h(
    'fieldset',
    { class: 'pivot-options', 'data-testid': 'pivot-options' },
    h('legend', {}, 'Pivot calibration options'),
    field('Method', 'method', method, undefined),
    methodHelp,
    ransacBox,
    iterativeBox,
    field('Monte-Carlo samples of the predicted error (optional)', 'predict_samples', samples, "With the tracker's active model: also estimate the predicted calibration error by simulation."),
    field('Monte-Carlo seed (optional)', 'predict_seed', seed),
  );
  const val = (el: HTMLInputElement, def: number) => (el.value.trim() === '' || !Number.isFinite(el.valueAsNumber) ? def : el.valueAsNumber);
  const opt = (el: HTMLInputElement) => (el.value.trim() === '' || !Number.isFinite(el.valueAsNumber) ? null : el.valueAsNumber);
  const parse = () => parseParams(params);
  const show = (m: PivotMethod) => {
    ransacBox.hidden = m !== 'ransac';
    iterativeBox.hidden = m !== 'iterative';
    methodHelp.textContent = PIVOT_METHOD_HELP[m];
  };
  /** Controls → the editor's JSON. */
  const write = () => {
    const p = parse();
    const errorSlot = params.closest('form')?.querySelector('[data-field-error="params"]');
    if (!p) {
      if (errorSlot) errorSlot.textContent = 'The parameters are not a JSON object: fix them to apply the options.';
      return;
    }
    if (errorSlot) errorSlot.textContent = '';
    const m = method.value as PivotMethod;
    show(m);
    const o: PivotOptions = {
      method: m,
      ransac: {
        iterations: val(r.iterations, RANSAC_DEFAULTS.iterations),
        threshold_mm: val(r.threshold_mm, RANSAC_DEFAULTS.threshold_mm),
        consensus: val(r.consensus, RANSAC_DEFAULTS.consensus),
        seed: val(r.seed, RANSAC_DEFAULTS.seed),
        early_exit: r.early_exit.checked,
      },
      iterative: { k_sigma: val(it.k_sigma, ITERATIVE_DEFAULTS.k_sigma), max_iterations: val(it.max_iterations, ITERATIVE_DEFAULTS.max_iterations) },
      predict_samples: opt(samples),
      predict_seed: opt(seed),
    };
    seed.disabled = o.predict_samples == null;
    params.value = JSON.stringify(applyPivotOptions(p, o), null, 2);
  };
  /** The editor's JSON → controls (when it parses). */
  const sync = () => {
    const p = parse();
    if (!p) return;
    const o = readPivotOptions(p);
    method.value = o.method;
    r.iterations.value = String(o.ransac.iterations);
    r.threshold_mm.value = String(o.ransac.threshold_mm);
    r.consensus.value = String(o.ransac.consensus);
    r.seed.value = String(o.ransac.seed);
    r.early_exit.checked = !!o.ransac.early_exit;
    it.k_sigma.value = String(o.iterative.k_sigma);
    it.max_iterations.value = String(o.iterative.max_iterations);
    samples.value = o.predict_samples == null ? '' : String(o.predict_samples);
    seed.value = o.predict_seed == null ? '' : String(o.predict_seed);
    seed.disabled = o.predict_samples == null;
    show(o.method);
  };
  for (const el of [method, ...Object.values(r), ...Object.values(it), samples, seed]) el.addEventListener('change', write);
  return { box, sync };
}
