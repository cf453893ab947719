// Results: succeeded jobs by kind, and one job's result drawn as the paper does.
import type {
  CalibrationResult,
  FitResult,
  Job,
  LaparoscopeResult,
  Mat3,
  PivotResult,
  ReproduceResult,
  Session,
  SpinCalibrationResult,
  Tool,
  Vec3,
  VisibilityResult,
} from '../api/types';
import { looSamples } from '../api/types';
import { api, ApiError, downloadJson } from '../api/client';
import type { Route } from '../router';
import { href } from '../router';
import {
  calibrationFigure,
  correlationText,
  distanceSweepFigure,
  laparoscopeFigure,
  looFigure,
  parseDistanceSweep,
  pivotResidualsFigure,
  randomEllipseFigure,
  reproducePlots,
  spinAxisFigure,
  toolFigure,
  visibilityFigure,
} from '../lib/plots';
import { isFinal } from '../lib/sse';
import { add, empty, errorBox, fmt, h, plot, progressBar, table, when } from '../ui/dom';
import { modelView } from './models';
import { watchJob } from './watch';

export async function renderResults(root: HTMLElement, route: Route): Promise<(() => void) | void> {
  if (!route.args[0]) return resultList(root);
  const id = Number(route.args[0]);
  const job = await api.get<Job>(`/jobs/${id}`);
  const head = h('div', {});
  const body = h('div', { 'data-testid': 'result' });
  add(root, h('p', {}, h('a', { href: '#/results' }, '← results')), h('h2', {}, `Job #${job.id}: ${job.kind}`), head, body);
  const showHead = (j: Job) =>
    head.replaceChildren(
      h('p', {}, h('span', { class: `status ${j.status}`, 'data-testid': 'result-status' }, j.status), ' ', j.stage ?? '', ' ', j.finished_at ? ['finished ', when(j.finished_at)] : ''),
      isFinal(j.status) ? '' : progressBar(j.progress ?? 0),
      j.error ? errorBox(`${j.error.title}: ${j.error.detail}`) : '',
      h('details', {}, h('summary', {}, 'Parameters'), h('pre', {}, JSON.stringify(j.params, null, 2))),
    );
  showHead(job);
  let drawn = false;
  const draw = async (j: Job) => {
    if (j.status !== 'succeeded' || drawn) return;
    drawn = true; // the final status may be reported more than once
    try {
      const result = await api.get<unknown>(`/jobs/${j.id}/result`);
      body.replaceChildren(
        h('div', { class: 'row' }, h('button', { type: 'button', onclick: () => downloadJson(`job-${j.id}-${j.kind}.json`, result) }, 'Download result JSON')),
      );
      await renderResult(body, j, result);
    } catch (e) {
      body.replaceChildren(errorBox(e));
    }
  };
  if (isFinal(job.status)) {
    await draw(job);
    return;
  }
  add(body, empty('Waiting for the job to finish…'));
  return watchJob(job, (j) => {
    showHead(j);
    if (isFinal(j.status)) void draw(j);
  });
}

async function resultList(root: HTMLElement): Promise<void> {
  add(root, h('h2', {}, 'Results'));
  const done = (await api.list<Job>('/jobs?status=succeeded', true)).filter((j) => j.status === 'succeeded');
  if (!done.length) {
    add(root, empty('No finished jobs yet: start one on the Jobs page.', 'results-empty'));
    return;
  }
  const byKind = new Map<string, Job[]>();
  for (const j of done) (byKind.get(j.kind) ?? byKind.set(j.kind, []).get(j.kind)!).push(j);
  for (const [kind, js] of byKind) {
    add(
      root,
      h('h3', {}, kind),
      table(['job', 'finished', 'parameters'], js.sort((a, b) => b.id - a.id).map((j) => [h('a', { href: href('results', [j.id]) }, `#${j.id}`), when(j.finished_at), h('code', {}, JSON.stringify(j.params).slice(0, 120))])),
    );
  }
}

/** Draws one result; each kind as the paper's figures. */
export async function renderResult(box: HTMLElement, job: Job, result: unknown): Promise<void> {
  switch (job.kind) {
    case 'pivot_calibration':
      return pivotView(box, job, result as PivotResult);
    case 'spin_calibration':
      return spinView(box, job, result as SpinCalibrationResult);
    case 'fit_error_model':
      return fitView(box, job, result as FitResult);
    case 'simulate_visibility':
      return visibilityView(box, result as VisibilityResult);
    case 'simulate_calibration':
      return calibrationView(box, result as CalibrationResult);
    case 'simulate_laparoscope':
      return laparoscopeView(box, result as LaparoscopeResult);
    case 'reproduce_paper':
      return claimsView(box, result as ReproduceResult);
    case 'reference_body':
      return referenceBodyView(box, result as Record<string, unknown>);
    case 'validate_estimation':
      return validationView(box, result as Parameters<typeof validationView>[1]);
    case 'synthesize_session': {
      const id = (result as { session?: number }).session;
      add(box, h('p', {}, 'Stored session: ', id != null ? h('a', { href: href('sessions', [id]) }, `#${id}`) : '—'));
      return;
    }
    default:
      add(box, keyValues(result as Record<string, unknown>));
  }
}

function keyValues(o: Record<string, unknown>, keys?: string[]): HTMLElement {
  const ks = keys ?? Object.keys(o ?? {});
  return table(['', 'value'], ks.filter((k) => o[k] !== undefined).map((k) => [k, typeof o[k] === 'object' && !Array.isArray(o[k]) ? h('code', {}, JSON.stringify(o[k])) : fmt(o[k])]), { class: 'kv' });
}

async function pivotView(box: HTMLElement, job: Job, r: PivotResult): Promise<void> {
  const residuals = r.residuals_mm ?? [];
  const outliers = r.outliers ?? [];
  const inliers = r.inliers ?? [];
  const m = r.motion;
  const frameOf = (i: number) => (r.pose_frames?.length === residuals.length ? r.pose_frames[i] : undefined);
  const poseList = (idx: readonly number[], max = 12) =>
    idx.length ? ` (pose${idx.length === 1 ? '' : 's'} ${idx.slice(0, max).map((i) => (frameOf(i) != null ? `${i} = frame ${frameOf(i)}` : String(i))).join(', ')}${idx.length > max ? ', …' : ''})` : '';
  const summary = table(
    ['', 'value'],
    [
      ['method', h('span', { 'data-testid': 'pivot-method' }, methodText(r))],
      ['tip p (tool frame, mm)', h('span', { 'data-testid': 'pivot-tip' }, fmt(r.tip))],
      ['divot q (tracker frame, mm)', fmt(r.divot)],
      ['PTS RMS over the inliers (mm)', h('span', { 'data-testid': 'pivot-pts-rms' }, fmt(r.pts_rms_mm))],
      ['PTS mean / max over the inliers (mm)', `${fmt(r.pts_mean_mm)} / ${fmt(r.pts_max_mm)}`],
      ['residual: RMS of the 3N components (mm)', fmt(r.component_rms_mm)],
      ['condition number', fmt(r.condition_number)],
      ['poses', h('span', { 'data-testid': 'pivot-poses' }, String(residuals.length))],
      ['inliers (used by the final fit)', [h('span', { 'data-testid': 'pivot-inliers' }, String(inliers.length)), r.frames_used != null && r.frames_used !== inliers.length ? ` (frames used: ${r.frames_used})` : '']],
      ['outliers (left out)', [h('span', { 'data-testid': 'pivot-outliers', class: outliers.length ? 'bad' : undefined }, String(outliers.length)), poseList(outliers)]],
      ['iterations', fmt(r.iterations)],
      ...(m
        ? [
            ['rotation spread (°): two swings, the spin', fmt(m.rotation_spread_deg, 3)],
            ['swing (°)', [h('span', { 'data-testid': 'pivot-swing', class: m.swing_deg >= m.min_swing_deg ? 'ok' : 'bad' }, fmt(m.swing_deg, 3)), ` (at least ${fmt(m.min_swing_deg, 3)})`]],
            ['rank of the eq. 7 system', `${m.rank} of 6`],
          ]
        : []),
    ],
    { class: 'kv', 'data-testid': 'pivot-summary' },
  );
  add(
    box,
    h('h3', {}, 'Pivot calibration'),
    h(
      'div',
      { class: 'columns pivot-columns' },
      h(
        'section',
        { class: 'card', 'data-testid': 'pivot-pts' },
        h('h4', {}, 'Calibration and pointer tip spread (PTS)'),
        summary,
        r.tip_covariance_mm2?.length
          ? h('div', {}, h('h4', {}, 'Tip covariance from the residuals (tool frame, mm²)'), matrix(r.tip_covariance_mm2, { 'data-testid': 'pivot-tip-covariance' }))
          : null,
      ),
      predictedCard(r),
    ),
    r.warnings?.length ? h('div', {}, h('h4', {}, 'Warnings'), h('ul', { class: 'warnings', 'data-testid': 'pivot-warnings' }, r.warnings.map((w) => h('li', {}, w)))) : null,
    h('h4', {}, 'Residual of every pose'),
    residuals.length ? plot(pivotResidualsFigure(r), 'plot-pivot-residuals') : empty('The result has no per-pose residuals.', 'pivot-no-residuals'),
    h(
      'p',
      { class: 'hint' },
      `|PTS_i| = |R_i p + T_i − q| of every pose, from the result, against the ${r.pose_frames?.length ? 'session frame each pose was registered from' : 'pose index'}; `,
      'outliers (red ×) were left out of the final fit; dashed: the PTS RMS over the inliers.',
    ),
  );
  // The calibrated tip drawn in the tool's geometry (the session's tool, or the one the job named).
  const tool = await jobTool(job);
  if (tool) add(box, h('h4', {}, 'Calibrated tip in the tool frame'), plot(toolFigure({ ...tool, name: `${tool.name} with the calibrated tip`, tip: r.tip as Vec3 }), 'plot-tip', 460));
}

/** The tool a job ran with: the one it named, else its session's (null when neither is found). */
async function jobTool(job: Job): Promise<Tool | null> {
  const sid = Number(job.params.session);
  const session = Number.isFinite(sid) ? await api.getOrNull<Session>(`/sessions/${sid}`).catch(() => null) : null;
  const toolName = (job.params.tool as string | undefined) ?? session?.tool;
  return toolName ? await api.getOrNull<Tool>(`/tools/${encodeURIComponent(toolName)}`).catch(() => null) : null;
}

const deg = (v: number | null | undefined) => (v == null ? '—' : `${fmt(v)}°`);
/** A unit vector with 6 decimals, the full values in `data-value`. */
const vector = (v: readonly number[] | null | undefined, testid?: string) =>
  h('span', { 'data-testid': testid, 'data-value': v ? JSON.stringify(v) : undefined }, v ? `[${v.map((x) => x.toFixed(6)).join(', ')}]` : '—');

async function spinView(box: HTMLElement, job: Job, r: SpinCalibrationResult): Promise<void> {
  const tipSource = job.params.pivot_job != null ? ` (from pivot calibration job #${job.params.pivot_job})` : job.params.tip != null ? ' (given)' : '';
  const summary = table(
    ['', 'value'],
    [
      ['shaft axis (tool frame, unit)', vector(r.axis, 'spin-axis')],
      ['shaft direction (tracker frame, unit)', vector(r.axis_tracker, 'spin-axis-tracker')],
      ['uncertainty of the axis, RMS', h('span', { 'data-testid': 'spin-uncertainty' }, deg(r.uncertainty_deg))],
      ['per-pose angular noise (residuals)', deg(r.noise_deg)],
      ['spin about the shaft: RMS / range', [h('span', { 'data-testid': 'spin-rms' }, deg(r.spin_rms_deg)), ' / ', h('span', { 'data-testid': 'spin-range' }, deg(r.spin_range_deg))]],
      ['wobble: RMS angle of each pose’s shaft to the mean', h('span', { 'data-testid': 'spin-wobble' }, deg(r.wobble_deg))],
      ['frames used', h('span', { 'data-testid': 'spin-frames' }, fmt(r.frames_used))],
      ['tip (tool frame, mm)', [h('span', { 'data-testid': 'spin-tip' }, r.tip ? fmt(r.tip) : 'none'), tipSource]],
    ],
    { class: 'kv', 'data-testid': 'spin-summary' },
  );
  add(
    box,
    h('h3', {}, 'Spin calibration: the shaft axis'),
    h(
      'div',
      { class: 'columns' },
      h(
        'section',
        { class: 'card' },
        summary,
        r.tip ? h('p', { class: 'hint' }, 'The axis points from the tip towards the tool origin.') : null,
      ),
      h(
        'section',
        { class: 'card' },
        h('h4', {}, 'Axis covariance (tool frame, rad², rank 2)'),
        r.axis_covariance_rad2?.length ? matrix(r.axis_covariance_rad2, { 'data-testid': 'spin-axis-covariance' }) : empty('The result has no covariance.'),
        r.tip_frame?.length
          ? h(
              'div',
              {},
              h('h4', {}, 'Tip frame → tool coordinates (origin at the tip, z along the axis)'),
              table(['tool', 'tip x', 'tip y', 'tip z (axis)', 'tip origin (mm)'], r.tip_frame.map((row, i) => [['x', 'y', 'z', ''][i] ?? '', ...row.map((v) => fmt(v, 6))]), { class: 'matrix', 'data-testid': 'spin-tip-frame' }),
            )
          : null,
      ),
    ),
  );
  // The result's tool is a ToolSpec as GET /tools returns it.
  const stored = (r.tool ?? null) as Tool | null;
  if (stored) add(box, storeToolForm(stored));
  const tool = stored?.markers?.length ? stored : await jobTool(job);
  if (tool) add(box, h('h4', {}, 'The shaft axis in the tool frame'), plot(spinAxisFigure(tool, r), 'plot-spin-axis', 480));
  else add(box, empty('No tool to draw the axis in.', 'spin-no-tool'));
}

/** "Store as a tool…": asks for a name, POSTs the result's tool under it and shows the 201, 409 or 422. */
function storeToolForm(tool: Tool): HTMLElement {
  const name = h('input', { type: 'text', value: `${tool.name}-tip`, maxlength: 64, spellcheck: 'false', autocomplete: 'off', 'data-testid': 'spin-store-name', 'aria-label': 'tool name' });
  const outcome = h('div', { 'data-testid': 'spin-store-result', role: 'status' });
  const submit = h('button', { type: 'submit', 'data-testid': 'spin-store-submit' }, 'Store');
  const form = h('form', { class: 'row', 'data-testid': 'spin-store-form', hidden: true }, h('label', { class: 'inline' }, 'Tool name ', name), ' ', submit);
  const open = h('button', { type: 'button', 'data-testid': 'spin-store-tool', onclick: () => {
    form.hidden = false;
    name.focus();
    name.select();
  } }, 'Store as a tool…');
  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    const wanted = name.value.trim();
    submit.disabled = true;
    outcome.replaceChildren();
    delete outcome.dataset.status;
    try {
      const { builtin: _b, ...body } = tool; // a copy of a canonical tool is not canonical
      const stored = await api.post<Tool>('/tools', { ...body, name: wanted });
      const n = stored?.name ?? wanted;
      outcome.dataset.status = '201';
      outcome.replaceChildren(h('p', { class: 'ok' }, 'Stored as tool ', h('a', { href: href('tools', [n]), 'data-testid': 'spin-stored-tool' }, n), '.'));
    } catch (e) {
      const p = e instanceof ApiError ? e.problem : null;
      outcome.dataset.status = String(p?.status ?? 0);
      const lines =
        p?.errors?.length
          ? p.errors.map((x) => (x.field ? `${x.field}: ${x.message}` : x.message))
          : [p?.status === 409 ? `A tool named ${wanted} exists: choose another name.` : p ? (p.detail ? `${p.title}: ${p.detail}` : p.title) : String(e)];
      outcome.replaceChildren(
        h('p', { class: 'error', role: 'alert' }, p?.status === 409 ? 'Not stored: the name is taken. ' : 'Not stored. ', p?.detail && p.errors?.length ? p.detail : ''),
        h('ul', { class: 'errors' }, lines.map((l) => h('li', {}, l))),
      );
      if (p?.status === 409 || p?.errors?.some((x) => x.field === 'name')) name.setAttribute('aria-invalid', 'true');
    } finally {
      submit.disabled = false;
    }
  });
  name.addEventListener('input', () => name.removeAttribute('aria-invalid'));
  return h(
    'section',
    { class: 'card', 'data-testid': 'spin-store' },
    h('h4', {}, 'The tool with its tip and shaft axis'),
    h('div', { class: 'row' }, open, ' ', h('button', { type: 'button', onclick: () => downloadJson(`${tool.name}-tip.json`, tool) }, 'Download tool JSON')),
    form,
    outcome,
  );
}

/** The method and the settings it ran with. */
function methodText(r: PivotResult): string {
  if (r.method === 'ransac' && r.ransac) {
    const s = r.ransac;
    return `ransac: ${s.iterations} models tried, inlier threshold ${fmt(s.threshold_mm)} mm, consensus ${fmt(s.consensus)}, seed ${s.seed}, ${s.early_exit ? 'early exit' : 'no early exit'}`;
  }
  if (r.method === 'iterative' && r.iterative) return `iterative: k = ${fmt(r.iterative.k_sigma)} σ, at most ${r.iterative.max_iterations} solves`;
  return r.method ?? '—';
}

/** The calibration error the tracker's active model predicts for these poses, or why there is none. */
function predictedCard(r: PivotResult): HTMLElement {
  const card = h('section', { class: 'card predicted', 'data-testid': 'pivot-predicted' }, h('h4', {}, 'Predicted calibration error (error model)'));
  const p = r.predicted_error;
  if (!p) {
    add(
      card,
      h(
        'p',
        { class: 'empty', 'data-testid': 'pivot-predicted-unavailable' },
        r.predicted_error_unavailable ? `Not predicted: ${r.predicted_error_unavailable}` : 'The result carries no predicted calibration error.',
      ),
    );
    return card;
  }
  const u = p.understatement;
  const factor =
    u == null || !Number.isFinite(u) ? '—' : u >= 1 ? `the residuals understate the predicted error ${fmt(u, 3)}×` : `the residuals overstate the predicted error (×${fmt(u, 3)})`;
  const mc = p.monte_carlo;
  add(
    card,
    h(
      'p',
      { class: 'hint' },
      p.tracker ? ['Tracker ', h('a', { href: href('trackers', [p.tracker]) }, p.tracker), `, its active model #${p.model_id}`] : p.model,
      ': first-order propagation of the model through registration and eq. 7 (tool frame).',
    ),
    h('p', { 'data-testid': 'pivot-predicted-summary' }, p.summary),
    table(
      ['', 'value'],
      [
        ['predicted RMS tip error (mm)', h('span', { 'data-testid': 'pivot-predicted-rms' }, fmt(p.rms_mm))],
        ['RMS tip error the residuals suggest, √tr C (mm)', fmt(p.residual_rms_mm)],
        ['understatement: predicted / residual', [h('span', { class: 'factor', 'data-testid': 'pivot-understatement' }, u != null && Number.isFinite(u) ? `${fmt(u, 3)}×` : '—'), h('br', {}), h('small', { class: 'hint' }, factor)]],
        ['predicted bias (mm)', fmt(p.bias_mm)],
      ],
      { class: 'kv' },
    ),
    h('h4', {}, 'Predicted tip error covariance (tool frame, mm²)'),
    matrix(p.covariance_mm2, { 'data-testid': 'pivot-predicted-covariance' }),
    mc
      ? h(
          'div',
          { 'data-testid': 'pivot-monte-carlo' },
          h('h4', {}, `Monte-Carlo: ${mc.samples} samples, seed ${mc.seed}`),
          table(
            ['', 'value'],
            [
              ['RMS tip error (mm)', h('span', { 'data-testid': 'pivot-monte-carlo-rms' }, fmt(mc.rms_mm))],
              ['bias (mm)', fmt(mc.bias_mm)],
            ],
            { class: 'kv' },
          ),
          h('details', {}, h('summary', {}, 'Covariance (tool frame, mm²)'), matrix(mc.covariance_mm2)),
        )
      : null,
  );
  return card;
}

function matrix(m: Mat3 | number[][], attrs: Record<string, unknown> = {}): HTMLElement {
  return table(['', 'X', 'Y', 'Z'], m.map((row, i) => ['XYZ'[i], ...row.map((v) => fmt(v))]), { class: 'matrix', ...attrs });
}

const PAPER_RANDOM: Mat3 = [
  [0.023 ** 2, 0, 0],
  [0, 0.026 ** 2, 0],
  [0, 0, 0.11 ** 2],
];

function fitView(box: HTMLElement, job: Job, r: FitResult): void {
  const d = r.diagnostics ?? {};
  const samples = looSamples(r);
  const xyz = (v?: { x: number; y: number; z: number }) => (v ? [v.x, v.y, v.z] : undefined);
  add(
    box,
    h('h3', {}, 'Fitted error model', r.model_id != null ? ` (model #${r.model_id}${r.version != null ? `, version ${r.version}` : ''})` : ''),
    r.model_id != null && job.params.tracker
      ? h('p', {}, r.activated ? 'Activated. ' : r.activated === false ? 'Not activated. ' : '', h('a', { href: href('trackers', [String(job.params.tracker)]) }, `Tracker ${job.params.tracker}: versions and activation`))
      : null,
    keyValues({
      method: d.method,
      reference: d.reference,
      frames_used: d.frames_used,
      samples: typeof d.samples === 'number' ? d.samples : undefined,
      residual_rms_mm: xyz(d.residual_rms_mm),
      random_sigma_mm: xyz(d.random?.sigma_mm),
      random_frames_used: d.random?.frames_used,
      random_worst_condition: d.random?.worst_condition,
    }),
    d.notes?.length ? h('ul', { class: 'notes' }, d.notes.map((n) => h('li', {}, n))) : null,
  );
  const sys = r.model?.systematic;
  if (samples?.length || sys) {
    add(box, plot(looFigure(samples, sys), 'plot-loo', 560));
    if (!samples?.length) add(box, h('p', { class: 'hint' }, 'The result has no leave-one-out samples: only the fitted curves are drawn.'));
  }
  add(box, modelView(r.model, { fileName: `model-${r.model_id ?? job.id}.json`, withPlot: true, testid: 'fit-model' }));
  if (r.model?.random?.covariance) {
    add(box, plot(randomEllipseFigure([{ label: 'estimated', covariance: r.model.random.covariance }, { label: 'paper Fig. 6 (0.023, 0.026, 0.110)', covariance: PAPER_RANDOM }]), 'plot-ellipses', 360));
  }
  if (d.correlations) {
    const order = ['theta', 'phi', 'x', 'y', 'z', 'speed'];
    const rank = (k: string) => (order.includes(k) ? order.indexOf(k) : order.length);
    const rows = Object.entries(d.correlations)
      .sort(([a], [b]) => rank(a) - rank(b))
      .map(([k, v]) => [k === 'theta' ? 'θ' : k === 'phi' ? 'φ' : k, fmt(v?.x, 3), fmt(v?.y, 3), fmt(v?.z, 3)]);
    add(box, h('h4', {}, 'Correlation of the leave-one-out error with each variable'), table(['variable', 'X', 'Y', 'Z'], rows));
  }
}

function visibilityView(box: HTMLElement, r: VisibilityResult): void {
  add(box, plot(visibilityFigure(r), 'plot-visibility'));
  if (r.models?.some((m) => m.rms_difference_to_measured_mm != null)) {
    add(
      box,
      h('h4', {}, 'How well each model follows the measured curve (R3)'),
      table(['model', 'RMS difference to measured (mm)'], r.models.map((m) => [m.label, fmt(m.rms_difference_to_measured_mm)])),
    );
  }
  if (r.masking_order?.length) {
    add(
      box,
      h('details', {}, h('summary', {}, `Masking order (most oblique first)${r.frames_used != null ? `, ${r.frames_used} frames` : ''}`),
        table(['#', 'marker', 'mean angle to the camera (°)'], r.masking_order.map((id, i) => [String(i + 1), id, fmt(r.mean_angle_deg?.[i])]))),
    );
  }
  const heads = ['markers seen', 'measured', ...(r.corrected_e_cal_mm?.length ? ['corrected'] : []), ...(r.models ?? []).map((m) => m.label)];
  add(
    box,
    table(
      heads,
      (r.visible_counts ?? []).map((n, i) => [String(n), fmt(r.measured_e_cal_mm?.[i]), ...(r.corrected_e_cal_mm?.length ? [fmt(r.corrected_e_cal_mm[i])] : []), ...(r.models ?? []).map((m) => fmt(m.e_cal_mm?.[i]))]),
    ),
  );
}

function calibrationView(box: HTMLElement, r: CalibrationResult): void {
  add(
    box,
    plot(calibrationFigure(r), 'plot-calibration'),
    table(
      ['model', 'PTS RMS mean', 'median', 'sd', 'E_cal mean', 'median', 'sd', 'corr(PTS, E_cal)'],
      (r.models ?? []).map((m) => [m.label, fmt(m.pts_rms_mm?.mean), fmt(m.pts_rms_mm?.median), fmt(m.pts_rms_mm?.sd), fmt(m.e_cal_mm?.mean), fmt(m.e_cal_mm?.median), fmt(m.e_cal_mm?.sd), correlationText(m)]),
    ),
  );
}

function laparoscopeView(box: HTMLElement, r: LaparoscopeResult): void {
  add(box, plot(laparoscopeFigure(r.rows ?? []), 'plot-laparoscope'));
  const sweep = parseDistanceSweep(r.distance_sweep);
  if (sweep.length) add(box, plot(distanceSweepFigure(sweep), 'plot-distance'));
  add(box, table(['collar', 'model', 'obscured', 'RMS projected error (mm)'], (r.rows ?? []).map((x) => [x.collar, x.model, String(x.obscured), fmt(x.rms_projected_error_mm)])));
}

function claimsView(box: HTMLElement, r: ReproduceResult): void {
  const claims = r.claims ?? [];
  const held = claims.filter((c) => c.holds).length;
  add(
    box,
    h('h3', {}, `Claims: ${held} of ${claims.length} hold`),
    r.quick != null ? h('p', { class: 'hint' }, r.quick ? `Quick run (seed ${r.seed ?? '—'}). ${r.sizes?.quick_changes ?? ''}` : `Full run (seed ${r.seed ?? '—'}).`) : null,
    table(
      ['', 'claim', 'paper', 'measured', 'holds'],
      claims.map((c) => [c.id, c.claim, fmt(c.paper), fmt(c.measured), h('span', { class: c.holds ? 'ok' : 'bad' }, c.holds ? '✓ holds' : '✗ does not hold')]),
      { 'data-testid': 'claims' },
    ),
  );
  // The paper's figures, drawn from each claim's computed `figures`; a claim without them has no plot.
  const plots = reproducePlots(claims);
  if (plots.length) add(box, h('h3', {}, "The paper's figures, reproduced"));
  for (const p of plots) {
    const drawn = p.claims.map((id) => claims.find((c) => c.id === id)).filter((c) => c != null);
    add(
      box,
      h(
        'figure',
        { class: 'reproduce-figure', 'data-testid': `figure-reproduce-${p.key}` },
        plot(p.figure, `plot-reproduce-${p.key}`, (p.figure.layout.height as number | undefined) ?? 420),
        h(
          'figcaption',
          { class: 'hint', 'data-testid': `caption-reproduce-${p.key}` },
          drawn.map((c) => h('span', { class: c.holds ? 'ok' : 'bad' }, `${c.id} ${c.holds ? '✓' : '✗'} `)),
          p.caption,
        ),
      ),
    );
  }
  add(
    box,
    claims.some((c) => c.figures != null)
      ? h('details', {}, h('summary', {}, 'The numbers, machine-readable'), h('pre', {}, JSON.stringify(Object.fromEntries(claims.map((c) => [c.id, c.figures])), null, 2)))
      : null,
  );
}

type Xyz = { x: number; y: number; z: number };
type Table4 = {
  mean_abs_true?: Xyz;
  mean_abs_estimated?: Xyz;
  mean_abs_difference?: Xyz;
  percent?: Xyz;
  difference_percent?: Xyz;
  method?: string;
  reference?: string;
  samples?: number;
  frames_used?: number;
  shape?: Table4;
};
const xyzRow = (label: string, v: Xyz | undefined, unit = '') => [label, ...(['x', 'y', 'z'] as const).map((a) => (v ? fmt(v[a]) + unit : '—'))];

/** Paper Table 4 statistics of one estimate: mean |f| over θ, φ ∈ ±range, true against estimated. */
function table4(t: Table4): HTMLElement {
  return table(['', 'X', 'Y', 'Z'], [
    xyzRow('mean |f| true (mm)', t.mean_abs_true),
    xyzRow('mean |f| estimated (mm)', t.mean_abs_estimated),
    xyzRow('mean |f_est − f_true| (mm)', t.mean_abs_difference),
    xyzRow('size of the estimate vs truth', t.percent, ' %'),
    ...(t.difference_percent ? [xyzRow('difference / mean |f| true (Table 4)', t.difference_percent, ' %')] : []),
  ]);
}

function validationView(box: HTMLElement, r: { random?: { sigma_true?: Xyz; sigma_estimated?: Xyz; percent?: Xyz; frames_used?: number }; systematic?: Table4; variants?: Table4[]; half_range_deg?: number }): void {
  const rnd = r.random ?? {};
  const range = r.half_range_deg ?? 60;
  const label = (t: Table4) => [t.method && `method ${t.method}`, t.reference && `${t.reference} reference body`, t.samples != null && `${t.samples} samples`].filter(Boolean).join(', ');
  add(
    box,
    h('h3', {}, 'Random component (σ, mm)'),
    table(['', 'X', 'Y', 'Z'], [xyzRow('true', rnd.sigma_true), xyzRow('estimated', rnd.sigma_estimated), ...(rnd.percent ? [xyzRow('difference', rnd.percent, ' %')] : [])]),
  );
  const variants = r.variants?.length ? r.variants : r.systematic ? [r.systematic] : [];
  for (const v of variants) {
    add(
      box,
      h('h3', {}, `Systematic component over θ, φ ∈ ±${range}° (paper Table 4)`, label(v) ? ` — ${label(v)}` : ''),
      table4(v),
      v.shape ? h('details', {}, h('summary', {}, 'Shape only (the unobservable constant term dropped from both)'), table4(v.shape)) : null,
    );
  }
}

function referenceBodyView(box: HTMLElement, r: Record<string, unknown>): void {
  add(box, keyValues(r, ['iterations', 'max_change_mm', 'frames_used', 'nominal_fre_rms_mm', 'fre_rms_mm']));
  const tool = r.tool as Tool | undefined;
  if (tool?.markers) add(box, plot(toolFigure(tool), 'plot-tool', 480), h('button', { type: 'button', onclick: () => downloadJson(`${tool.name}-refined.json`, tool) }, 'Download refined tool JSON'));
}

