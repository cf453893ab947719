// The real-time endpoints on the tracker page: "Predict error" asks
// POST /predict for the error at a stored tool's targets at a typed pose,
// under the tracker's active model or the builtin paper-table3, and shows per
// target the RMS and bias, and first the markers whose angles needed the
// model's domain clamp (f held at the domain's edge there, not fitted).
import type { Mat3, ModelRef, PredictRequest, PredictResponse, TargetError, Tool, Tracker, Vec3 } from '../api/types';
import { api } from '../api/client';
import { eulerXyzToRotation, parseIdList } from '../lib/pose';
import { clearFormErrors, empty, field, fmt, h, showFormError, table } from '../ui/dom';

/** The form's fields, as `errors[].field` paths map onto them (`pose.rotation` → rotation, `visible[2]` → visible). */
const FIELDS = ['tool', 'model', 'rotation', 'translation', 'visible', 'targets'];
const ALIASES = { model_id: 'model', builtin: 'model', inline: 'model' };
const DEFAULT_TRANSLATION: Vec3 = [-235, -140, -2200];
const BUILTIN = 'paper-table3';

/** The "Predict error" card of a tracker. */
export function predictPanel(t: Tracker): HTMLElement {
  const tool = h('select', { required: true, 'data-testid': 'predict-tool' }, h('option', { value: '' }, 'loading tools…'));
  const toolHint = h('small', { class: 'hint tool-markers', 'data-testid': 'predict-tool-markers' });
  const active = t.active_model_id;
  const model = h(
    'select',
    { 'data-testid': 'predict-model' },
    h('option', { value: 'active', disabled: active == null }, active != null ? `active model #${active} of ${t.name}` : `active model of ${t.name} (none)`),
    h('option', { value: 'builtin' }, `builtin ${BUILTIN} (the paper's Table 3)`),
  );
  model.value = active != null ? 'active' : 'builtin';
  const num = (testid: string, value: number, label: string) =>
    h('input', { type: 'number', step: 'any', required: true, value, 'data-testid': testid, 'aria-label': label });
  const angles = (['x', 'y', 'z'] as const).map((a) => num(`predict-euler-${a}`, 0, `rotation about ${a.toUpperCase()} (degrees)`));
  const translation = (['x', 'y', 'z'] as const).map((a, i) => num(`predict-t-${a}`, DEFAULT_TRANSLATION[i], `translation ${a} (mm)`));
  const visible = h('input', { type: 'text', placeholder: 'every active marker', spellcheck: 'false', autocomplete: 'off', 'data-testid': 'predict-visible' });
  const slot = (name: string) => h('div', { class: 'field-error', 'data-field-error': name, role: 'alert' });
  const sub = (label: string, control: HTMLElement) => h('label', { class: 'inline' }, label, ' ', control);
  const matrixBox = h('div', { 'data-testid': 'predict-rotation-matrix' });
  const submit = h('button', { type: 'submit', 'data-testid': 'predict-submit' }, 'Predict');
  const result = h('div', { 'data-testid': 'predict-result', 'aria-live': 'polite' });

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
      h(
        'div',
        {},
        h(
          'fieldset',
          { name: 'rotation', 'data-testid': 'predict-rotation' },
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
          { name: 'translation', 'data-testid': 'predict-translation' },
          h('legend', {}, 'Translation T, mm (tracker frame)'),
          sub('x', translation[0]),
          sub('y', translation[1]),
          sub('z', translation[2]),
          slot('translation'),
        ),
      ),
    ),
    slot('targets'),
    h('div', { class: 'form-error', 'data-form-error': '', role: 'alert' }),
    h('div', { class: 'row' }, submit, h('small', { class: 'hint' }, "Targets: the tool's tip (tip) and its named targets.")),
  );

  let tools: Tool[] = [];
  const describeTool = () => {
    const tl = tools.find((x) => x.name === tool.value);
    toolHint.textContent = tl ? `Markers: ${tl.markers.map((m) => m.id).join(', ')}${tl.tip ? '; tip' : ''}${tl.targets && Object.keys(tl.targets).length ? `; targets ${Object.keys(tl.targets).join(', ')}` : ''}` : '';
  };
  tool.addEventListener('change', describeTool);
  void api
    .list<Tool>('/tools')
    .then((list) => {
      tools = list;
      tool.replaceChildren(...list.map((x) => h('option', { value: x.name }, x.name)));
      if (!list.length) tool.replaceChildren(h('option', { value: '' }, 'no stored tools'));
      else tool.value = list.some((x) => x.name === 'standard-pointer') ? 'standard-pointer' : list[0].name;
      describeTool();
    })
    .catch((e) => showFormError(form, e, FIELDS));

  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    clearFormErrors(form);
    const rotation = rotationOf();
    const T = translation.map((x) => x.valueAsNumber);
    if (!rotation) return showFormError(form, new Error('Give three angles, in degrees.'), FIELDS);
    if (!T.every(Number.isFinite)) return showFormError(form, new Error('Give the translation: three numbers, mm.'), FIELDS);
    const ref: ModelRef = model.value === 'active' && active != null ? { model_id: active } : { builtin: BUILTIN };
    const ids = parseIdList(visible.value);
    const body: PredictRequest = { tool: tool.value, model: ref, pose: { rotation, translation: T }, ...(ids.length ? { visible: ids } : {}) };
    const euler = angles.map((a) => a.valueAsNumber) as Vec3;
    submit.disabled = true;
    result.replaceChildren(h('p', { class: 'hint' }, 'Predicting…'));
    try {
      const r = await api.post<PredictResponse>('/predict', body);
      result.replaceChildren(predictionView(r, body, euler));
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

/** The answer: the clamp and the warnings first, then one row per target. */
function predictionView(r: PredictResponse, req: PredictRequest, euler: Vec3): HTMLElement {
  const clamped = r.clamped_markers ?? [];
  const warnings = r.warnings ?? [];
  const ids = (list: string[]) => list.map((id, i) => [i ? ', ' : '', h('code', {}, id)]);
  const targets = Object.entries(r.targets ?? {});
  return h(
    'div',
    { class: 'prediction' },
    h(
      'div',
      {
        class: `callout ${clamped.length ? 'warn' : 'fine'}`,
        'data-testid': 'predict-clamped',
        'data-clamped': JSON.stringify(clamped),
        role: clamped.length ? 'alert' : 'status',
      },
      clamped.length
        ? [
            h('strong', {}, `Domain clamp: ${clamped.length} of ${r.visible.length} visible markers`),
            ' lie outside the model’s domain; their systematic error was evaluated at the clamped angles (f held at the domain’s edge, not fitted there): ',
            h('span', { class: 'ids' }, ids(clamped)),
            '.',
          ]
        : [h('strong', {}, 'No marker clamped:'), ` all ${r.visible.length} visible markers lie inside the model’s domain.`],
    ),
    warnings.length
      ? h('div', { class: 'callout warn' }, h('strong', {}, warnings.length === 1 ? 'Warning' : `Warnings (${warnings.length})`), h('ul', { class: 'warnings', 'data-testid': 'predict-warnings' }, warnings.map((w) => h('li', {}, w))))
      : null,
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
