// The real-time endpoints on the tracker page: "Predict error" asks
// POST /predict for the error at a stored tool's targets at a typed pose,
// under the tracker's active model or the builtin paper-table3, and shows per
// target the RMS and bias, and first the markers whose angles needed the
// model's domain clamp (f held at the domain's edge there, not fitted).
// "Correct a pose" sends POST /trackers/{tracker}/correct a pose as the
// tracker reported it (docs/method.md §3.8.1) and shows the pose corrected
// under the tracker's active model (or a model id), with the same clamp box.
import type { CorrectRequest, CorrectResponse, Mat3, ModelRef, PredictRequest, PredictResponse, TargetError, Tool, Tracker, Vec3 } from '../api/types';
import { api } from '../api/client';
import { eulerXyzToRotation, parseIdList } from '../lib/pose';
import { clearFormErrors, empty, field, fmt, h, showFormError, table } from '../ui/dom';

/** The form's fields, as `errors[].field` paths map onto them (`pose.rotation` → rotation, `visible[2]` → visible). */
const FIELDS = ['tool', 'model', 'rotation', 'translation', 'visible', 'targets'];
const ALIASES = { model_id: 'model', builtin: 'model', inline: 'model' };
/** The correct form's fields (`pose.translation` → translation; `markers` has no field here). */
const CORRECT_FIELDS = ['tool', 'model_id', 'rotation', 'translation'];
const DEFAULT_TRANSLATION: Vec3 = [-235, -140, -2200];
const BUILTIN = 'paper-table3';

const slot = (name: string) => h('div', { class: 'field-error', 'data-field-error': name, role: 'alert' });
const sub = (label: string, control: HTMLElement) => h('label', { class: 'inline' }, label, ' ', control);
const ids = (list: string[]) => list.map((id, i) => [i ? ', ' : '', h('code', {}, id)]);

/** The stored-tool picker of a real-time form (`<prefix>-tool`, standard-pointer chosen when stored), its markers in a hint under it. */
function toolPicker(prefix: string, onError: (e: unknown) => void): { select: HTMLSelectElement; hint: HTMLElement } {
  const select = h('select', { required: true, 'data-testid': `${prefix}-tool` }, h('option', { value: '' }, 'loading tools…'));
  const hint = h('small', { class: 'hint tool-markers', 'data-testid': `${prefix}-tool-markers` });
  let tools: Tool[] = [];
  const describeTool = () => {
    const tl = tools.find((x) => x.name === select.value);
    hint.textContent = tl ? `Markers: ${tl.markers.map((m) => m.id).join(', ')}${tl.tip ? '; tip' : ''}${tl.targets && Object.keys(tl.targets).length ? `; targets ${Object.keys(tl.targets).join(', ')}` : ''}` : '';
  };
  select.addEventListener('change', describeTool);
  void api
    .list<Tool>('/tools')
    .then((list) => {
      tools = list;
      select.replaceChildren(...list.map((x) => h('option', { value: x.name }, x.name)));
      if (!list.length) select.replaceChildren(h('option', { value: '' }, 'no stored tools'));
      else select.value = list.some((x) => x.name === 'standard-pointer') ? 'standard-pointer' : list[0].name;
      describeTool();
    })
    .catch(onError);
  return { select, hint };
}

/** The pose inputs of a real-time form: Euler angles (`<prefix>-euler-x`…) with the R they give, and T (`<prefix>-t-x`…). */
function poseInputs(prefix: string, legendT = 'Translation T, mm (tracker frame)') {
  const num = (testid: string, value: number, label: string) =>
    h('input', { type: 'number', step: 'any', required: true, value, 'data-testid': testid, 'aria-label': label });
  const angles = (['x', 'y', 'z'] as const).map((a) => num(`${prefix}-euler-${a}`, 0, `rotation about ${a.toUpperCase()} (degrees)`));
  const translation = (['x', 'y', 'z'] as const).map((a, i) => num(`${prefix}-t-${a}`, DEFAULT_TRANSLATION[i], `translation ${a} (mm)`));
  const matrixBox = h('div', { 'data-testid': `${prefix}-rotation-matrix` });
  const rotationOf = (): Mat3 | null => {
    const v = angles.map((a) => a.valueAsNumber);
    return v.every(Number.isFinite) ? eulerXyzToRotation(v[0], v[1], v[2]) : null;
  };
  const showMatrix = () => {
    const R = rotationOf();
    matrixBox.replaceChildren(
      R ? table(['R', '', '', ''], R.map((row, i) => [i === 1 ? '=' : '', ...row.map((v) => v.toFixed(6))]), { class: 'matrix compact' }) : empty('Three angles in degrees give R.'),
    );
  };
  angles.forEach((a) => a.addEventListener('input', showMatrix));
  showMatrix();
  const fieldsets = [
    h(
      'fieldset',
      { name: 'rotation', 'data-testid': `${prefix}-rotation` },
      h('legend', {}, 'Rotation: Euler angles, degrees'),
      sub('about X', angles[0]),
      sub('about Y', angles[1]),
      sub('about Z', angles[2]),
      h('small', { class: 'hint' }, 'R = Rx·Ry·Rz (right-handed; Rz acts on the tool first), x = R·p + T from tool to tracker coordinates.'),
      matrixBox,
      slot('rotation'),
    ),
    h(
      'fieldset',
      { name: 'translation', 'data-testid': `${prefix}-translation` },
      h('legend', {}, legendT),
      sub('x', translation[0]),
      sub('y', translation[1]),
      sub('z', translation[2]),
      slot('translation'),
    ),
  ];
  /** The pose typed, or what is missing. */
  const read = (): { rotation: Mat3; translation: Vec3; euler: Vec3 } | Error => {
    const rotation = rotationOf();
    const T = translation.map((x) => x.valueAsNumber) as Vec3;
    if (!rotation) return new Error('Give three angles, in degrees.');
    if (!T.every(Number.isFinite)) return new Error('Give the translation: three numbers, mm.');
    return { rotation, translation: T, euler: angles.map((a) => a.valueAsNumber) as Vec3 };
  };
  return { fieldsets, read };
}

/** The clamp box of an answer (`<prefix>-clamped`, the ids also in `data-clamped`): the clamped ids, or that none was. */
function clampedBox(prefix: string, clamped: string[], of: number, what: string): HTMLElement {
  return h(
    'div',
    {
      class: `callout ${clamped.length ? 'warn' : 'fine'}`,
      'data-testid': `${prefix}-clamped`,
      'data-clamped': JSON.stringify(clamped),
      role: clamped.length ? 'alert' : 'status',
    },
    clamped.length
      ? [
          h('strong', {}, `Domain clamp: ${clamped.length} of ${of} ${what}`),
          ' lie outside the model’s domain; their systematic error was evaluated at the clamped angles (f held at the domain’s edge, not fitted there): ',
          h('span', { class: 'ids' }, ids(clamped)),
          '.',
        ]
      : [h('strong', {}, 'No marker clamped:'), ` all ${of} ${what} lie inside the model’s domain.`],
  );
}

function warningsBox(prefix: string, warnings: string[]): HTMLElement | null {
  return warnings.length
    ? h('div', { class: 'callout warn' }, h('strong', {}, warnings.length === 1 ? 'Warning' : `Warnings (${warnings.length})`), h('ul', { class: 'warnings', 'data-testid': `${prefix}-warnings` }, warnings.map((w) => h('li', {}, w))))
    : null;
}

/** The "Predict error" card of a tracker. */
export function predictPanel(t: Tracker): HTMLElement {
  const { select: tool, hint: toolHint } = toolPicker('predict', (e) => showFormError(form, e, FIELDS));
  const active = t.active_model_id;
  const model = h(
    'select',
    { 'data-testid': 'predict-model' },
    h('option', { value: 'active', disabled: active == null }, active != null ? `active model #${active} of ${t.name}` : `active model of ${t.name} (none)`),
    h('option', { value: 'builtin' }, `builtin ${BUILTIN} (the paper's Table 3)`),
  );
  model.value = active != null ? 'active' : 'builtin';
  const pose = poseInputs('predict');
  const visible = h('input', { type: 'text', placeholder: 'every active marker', spellcheck: 'false', autocomplete: 'off', 'data-testid': 'predict-visible' });
  const submit = h('button', { type: 'submit', 'data-testid': 'predict-submit' }, 'Predict');
  const result = h('div', { 'data-testid': 'predict-result', 'aria-live': 'polite' });

  const form = h(
    'form',
    { class: 'predict-form', 'data-testid': 'predict-form' },
    h(
      'div',
      { class: 'columns' },
      h(
        'div',
        {},
        field('Tool (stored)', 'tool', tool),
        toolHint,
        field('Error model', 'model', model, active == null ? 'This tracker has no active model yet: the builtin one is used.' : undefined),
        field('Visible markers (optional)', 'visible', visible, 'Ids separated by commas; empty: every active marker is registered. At least 3.'),
      ),
      h('div', {}, ...pose.fieldsets),
    ),
    slot('targets'),
    h('div', { class: 'form-error', 'data-form-error': '', role: 'alert' }),
    h('div', { class: 'row' }, submit, h('small', { class: 'hint' }, "Targets: the tool's tip (tip) and its named targets.")),
  );

  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    clearFormErrors(form);
    const p = pose.read();
    if (p instanceof Error) return showFormError(form, p, FIELDS);
    const ref: ModelRef = model.value === 'active' && active != null ? { model_id: active } : { builtin: BUILTIN };
    const seen = parseIdList(visible.value);
    const body: PredictRequest = { tool: tool.value, model: ref, pose: { rotation: p.rotation, translation: p.translation }, ...(seen.length ? { visible: seen } : {}) };
    submit.disabled = true;
    result.replaceChildren(h('p', { class: 'hint' }, 'Predicting…'));
    try {
      const r = await api.post<PredictResponse>('/predict', body);
      result.replaceChildren(predictionView(r, body, p.euler));
    } catch (e) {
      // No stale answer under a pose it was not made for.
      result.replaceChildren();
      showFormError(form, e, FIELDS, ALIASES);
    } finally {
      submit.disabled = false;
    }
  });

  return h(
    'section',
    { class: 'card', 'data-testid': 'predict-panel' },
    h('h3', {}, 'Predict error'),
    h(
      'p',
      { class: 'hint' },
      'First-order prediction of the error at the tool’s targets for one pose (POST /predict, docs/method.md §6): the bias from the model’s systematic part f(θ, φ) of each registered marker, the covariance from its random part. ',
      'Outside the model’s domain of θ, φ, f is evaluated at the clamped angles: those markers are listed first.',
    ),
    form,
    result,
  );
}

/** The "Correct a pose" card of a tracker: a reported pose corrected under its active model (or a model id). */
export function correctPanel(t: Tracker): HTMLElement {
  const { select: tool, hint: toolHint } = toolPicker('correct', (e) => showFormError(form, e, CORRECT_FIELDS));
  const active = t.active_model_id;
  const modelId = h('input', {
    type: 'number',
    min: 1,
    step: 1,
    placeholder: active != null ? `the active model, #${active}` : 'the active model (none yet)',
    'data-testid': 'correct-model-id',
  });
  const pose = poseInputs('correct', 'Reported translation T, mm (tracker frame)');
  const submit = h('button', { type: 'submit', 'data-testid': 'correct-submit' }, 'Correct');
  const result = h('div', { 'data-testid': 'correct-result', 'aria-live': 'polite' });

  const form = h(
    'form',
    { class: 'predict-form correct-form', 'data-testid': 'correct-form' },
    h(
      'div',
      { class: 'columns' },
      h(
        'div',
        {},
        field('Tool (stored)', 'tool', tool),
        toolHint,
        field(
          'Model id (optional)',
          'model_id',
          modelId,
          active == null
            ? `${t.name} has no active model yet: fit and activate one, or give the id of one of its models.`
            : `Empty: the active model #${active} of ${t.name}; or a model of this tracker.`,
        ),
      ),
      h('div', {}, ...pose.fieldsets),
    ),
    h('div', { class: 'form-error', 'data-form-error': '', role: 'alert' }),
    h('div', { class: 'row' }, submit, h('small', { class: 'hint' }, 'Every active marker of the tool is taken as seen at the reported pose.')),
  );

  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    clearFormErrors(form);
    const p = pose.read();
    if (p instanceof Error) return showFormError(form, p, CORRECT_FIELDS);
    const id = modelId.value.trim() === '' ? null : modelId.valueAsNumber;
    if (id != null && !(Number.isInteger(id) && id >= 1)) return showFormError(form, new Error('The model id is a whole number ≥ 1, or empty for the active model.'), CORRECT_FIELDS);
    const body: CorrectRequest = { tool: tool.value, pose: { rotation: p.rotation, translation: p.translation }, ...(id != null ? { model_id: id } : {}) };
    submit.disabled = true;
    result.replaceChildren(h('p', { class: 'hint' }, 'Correcting…'));
    try {
      const r = await api.post<CorrectResponse>(`/trackers/${encodeURIComponent(t.name)}/correct`, body);
      result.replaceChildren(correctionView(r, body, p.euler));
    } catch (e) {
      // No stale answer under a pose it was not made for; "no active model" (404) lands in the general slot.
      result.replaceChildren();
      showFormError(form, e, CORRECT_FIELDS, { model: 'model_id' });
    } finally {
      submit.disabled = false;
    }
  });

  return h(
    'section',
    { class: 'card', 'data-testid': 'correct-panel' },
    h('h3', {}, 'Correct a pose'),
    h(
      'p',
      { class: 'hint' },
      `Corrects a pose as the tracker reported it for the systematic error of ${t.name}'s model (POST /trackers/${t.name}/correct, docs/method.md §3.8.1): `,
      'each marker’s θ, φ from the pose, f(θ, φ) subtracted, registered again until the pose settles. ',
      'Outside the model’s domain of θ, φ, f is taken at the clamped angles: those markers are listed first.',
    ),
    form,
    result,
  );
}

/** The corrected pose: the clamp and the warnings first, then R, T and how far T moved from the reported one. */
function correctionView(r: CorrectResponse, req: CorrectRequest, euler: Vec3): HTMLElement {
  const clamped = r.clamped_markers ?? [];
  const warnings = r.warnings ?? [];
  const given = Object.keys(r.corrected ?? {});
  const reported = (req.pose?.translation ?? [0, 0, 0]) as number[];
  const T = r.pose.translation as number[];
  const dT = [0, 1, 2].map((i) => T[i] - reported[i]);
  const moved = Math.hypot(...dT);
  const R = r.pose.rotation as number[][];
  return h(
    'div',
    { class: 'prediction correction' },
    clampedBox('correct', clamped, given.length, 'markers'),
    warningsBox('correct', warnings),
    h(
      'p',
      { class: 'hint', 'data-testid': 'correct-summary' },
      `Model #${r.model_id}; tool ${req.tool}; reported Euler (${euler.map((a) => fmt(a)).join(', ')})°, T = (${reported.map((v) => fmt(v)).join(', ')}) mm; markers: `,
      ids(given),
      '.',
    ),
    h(
      'div',
      { class: 'columns' },
      h(
        'div',
        {},
        h('h4', {}, 'Corrected rotation R'),
        table(['', 'X', 'Y', 'Z'], R.map((row, i) => ['XYZ'[i], ...row.map((v) => v.toFixed(6))]), { class: 'matrix compact', 'data-testid': 'correct-pose-rotation' }),
      ),
      h(
        'div',
        {},
        h('h4', {}, 'Corrected translation'),
        table(
          ['', 'x', 'y', 'z (mm)', '|·| (mm)'],
          [
            ['T', ...T.map((v) => fmt(v)), ''],
            ['ΔT = T − reported', ...dT.map((v) => fmt(v)), h('strong', { 'data-testid': 'correct-dt', 'data-value': moved }, fmt(moved))],
          ],
          { 'data-testid': 'correct-translation-table' },
        ),
      ),
    ),
    table(
      ['pose residual (mm)', 'FRE (mm)', 'expected FRE (mm)', 'iterations', 'converged'],
      [
        [
          h('strong', { 'data-testid': 'correct-residual', 'data-value': r.pose_residual_mm ?? '' }, r.pose_residual_mm != null ? fmt(r.pose_residual_mm) : '—'),
          fmt(r.fre_mm),
          r.expected_fre_mm != null ? fmt(r.expected_fre_mm) : '—',
          h('span', { 'data-testid': 'correct-iterations' }, String(r.iterations)),
          h('span', { 'data-testid': 'correct-converged', 'data-value': String(r.converged) }, r.converged ? 'yes' : 'no: the pose did not settle'),
        ],
      ],
      { 'data-testid': 'correct-stats' },
    ),
    h(
      'p',
      { class: 'hint' },
      'The pose residual: the largest distance, over the tool’s markers, tip and targets, between the corrected registration displaced by f and the reported pose. ',
      'Expected FRE: from the model’s random part (— without one).',
    ),
  );
}

/** The answer: the clamp and the warnings first, then one row per target. */
function predictionView(r: PredictResponse, req: PredictRequest, euler: Vec3): HTMLElement {
  const clamped = r.clamped_markers ?? [];
  const warnings = r.warnings ?? [];
  const targets = Object.entries(r.targets ?? {});
  return h(
    'div',
    { class: 'prediction' },
    clampedBox('predict', clamped, r.visible.length, 'visible markers'),
    warningsBox('predict', warnings),
    h(
      'p',
      { class: 'hint', 'data-testid': 'predict-summary' },
      `Model ${r.model}; tool ${typeof req.tool === 'string' ? req.tool : req.tool.name}; Euler (${euler.map((a) => fmt(a)).join(', ')})°, T = (${req.pose.translation.map((v) => fmt(v)).join(', ')}) mm; registered: `,
      ids(r.visible),
      '.',
    ),
    targets.length
      ? table(
          ['target', 'RMS (mm)', 'bias x', 'bias y', 'bias z (mm)', '|bias| (mm)', 'random √tr Σ (mm)', 'covariance (mm²)'],
          targets.map(([name, e]) => targetRow(name, e)),
          { 'data-testid': 'predict-targets' },
        )
      : empty('The answer holds no targets.'),
    h('p', { class: 'hint' }, 'RMS = √(|bias|² + tr Σ): the expected RMS error at the target; bias and Σ in tracker coordinates.'),
  );
}

function targetRow(name: string, e: TargetError): (HTMLElement | string)[] {
  const b = e.bias_mm ?? [];
  const trace = (e.covariance_mm2 ?? []).reduce((s, row, i) => s + (row[i] ?? 0), 0);
  const cov = e.covariance_mm2?.length
    ? h('details', {}, h('summary', {}, 'show'), table(['', 'X', 'Y', 'Z'], e.covariance_mm2.map((row, i) => ['XYZ'[i], ...row.map((v) => fmt(v))]), { class: 'matrix' }))
    : '—';
  return [
    h('code', {}, name),
    h('strong', { 'data-testid': `predict-rms-${name}`, 'data-value': e.rms_mm }, fmt(e.rms_mm)),
    ...[0, 1, 2].map((i) => fmt(b[i])),
    fmt(Math.hypot(...b)),
    fmt(Math.sqrt(Math.max(0, trace))),
    cov,
  ];
}
