// Parameters prefilled per job kind (docs/api.md, Jobs), from what the user was
// looking at: a tracker, a session, a tool.
import type { JobKind, IterativeSettings, PivotMethod, PivotParams, RansacSettings, SpinCalibrationParams, Vec3 } from '../api/types';

export interface JobContext {
  tracker?: string;
  session?: number;
  tool?: string;
  /** A second session (fit_error_model: random vs systematic). */
  session2?: number;
}

const diag = (s: [number, number, number]) => [
  [s[0] ** 2, 0, 0],
  [0, s[1] ** 2, 0],
  [0, 0, s[2] ** 2],
];

/** Independent model 3 of the paper's Table 5 (docs/method.md §5). */
const INDEPENDENT_MODEL_3 = { systematic: null, random: { kind: 'normal', covariance: diag([0.024, 0.023, 0.081]) } };
const PAPER = { builtin: 'paper-table3', label: 'two-component (paper Table 3)' };

export function defaultParams(kind: JobKind, ctx: JobContext = {}): Record<string, unknown> {
  const session = ctx.session ?? 1;
  const tracker = ctx.tracker ?? 'my-tracker';
  switch (kind) {
    case 'pivot_calibration':
    case 'spin_calibration':
      return { session, ...(ctx.tool ? { tool: ctx.tool } : {}) };
    case 'reference_body':
      return { session, tolerance_mm: 0.001, max_iterations: 20 };
    case 'fit_error_model':
      return {
        tracker,
        random_session: session,
        systematic_session: ctx.session2 ?? session,
        reference: 'stored',
        method: 'paper',
        activate: true,
      };
    case 'synthesize_session':
      return {
        tracker,
        tool: ctx.tool ?? 'composite',
        truth: { builtin: 'paper-table3' },
        motion: { kind: 'pivot', frames: 5530, frame_rate_hz: 30 },
        visibility_cone_deg: 70,
        seed: 1,
      };
    case 'simulate_calibration':
      return {
        tool: ctx.tool ?? 'standard-pointer',
        models: [PAPER, { inline: INDEPENDENT_MODEL_3, label: 'model 3 (independent)' }],
        poses: { synthetic: { kind: 'pivot', frames: 5838 } },
        n_poses: 100,
        repeats: 1000,
        seed: 1,
      };
    case 'simulate_visibility':
      return { session, models: [PAPER, { inline: INDEPENDENT_MODEL_3, label: 'independent' }], correction_model: { builtin: 'paper-table3' }, seed: 1 };
    case 'simulate_laparoscope':
      return {
        collars: ['collar-flat', 'collar-bumpy'],
        models: [PAPER, { inline: INDEPENDENT_MODEL_3, label: 'independent' }],
        poses: 6000,
        obscured: [0, 1, 2, 3, 4, 5, 6],
        distances_mm: [0, 10, 20, 50, 100, 150, 200, 300],
        seed: 1,
      };
    case 'validate_estimation':
      return { truth: { builtin: 'paper-table3' }, random_tool: 'standard-pointer', systematic_tool: 'composite', method: 'paper', seed: 1 };
    case 'reproduce_paper':
      return { quick: true, seed: 1 };
  }
}

export const KIND_HELP: Record<JobKind, string> = {
  pivot_calibration: 'Pivot calibration of a session (§5.2.2): tip, divot, pointer tip spread.',
  spin_calibration: 'Shaft axis of a tool spun about its shaft (tip fixed): the axis, its uncertainty, and the tool with its tip and axis to store.',
  reference_body: 'Refine a tool geometry from a session (§5.2.1).',
  fit_error_model: 'Fit the two-component error model of a tracker (§5.3–5.5); optionally activate it.',
  synthesize_session: 'Simulate a session of a tool on a tracker with a known error model.',
  simulate_calibration: 'Monte-Carlo pivot calibrations: PTS against E_cal (Fig. 13).',
  simulate_visibility: 'E_cal as markers are masked, with and without correction (Figs 11–12).',
  simulate_laparoscope: 'Laparoscope collars: projected target error vs obscured IREDs (Figs 16–17).',
  validate_estimation: 'Check that the estimation recovers a known model (Table 4).',
  reproduce_paper: "Run the paper's experiments R1–R7 and print the claim table.",
};

// ---- pivot_calibration: the method, its settings and the predicted-error Monte-Carlo ----

export const PIVOT_METHODS: readonly PivotMethod[] = ['algebraic', 'sphere', 'ransac', 'iterative'];

export const PIVOT_METHOD_HELP: Record<PivotMethod, string> = {
  algebraic: 'Least squares of every pose (paper eq. 7); no outlier rejection.',
  sphere: 'Sphere fit of the marker positions (Gauss–Newton); no outlier rejection.',
  ransac: 'RANSAC over 3-pose models (scikit-surgerycalibration), then a fit of the consensus set.',
  iterative: "Repeated fits dropping poses k·σ or more from the mean (PLUS's rejection).",
};

/** The server's defaults (RansacSettings, IterativeSettings in the OpenAPI document). */
export const RANSAC_DEFAULTS: RansacSettings = { iterations: 10, threshold_mm: 4, consensus: 0.25, seed: 0, early_exit: false };
export const ITERATIVE_DEFAULTS: IterativeSettings = { k_sigma: 3, max_iterations: 100 };

/** What the pivot form edits of the params; the rest (session, tool, …) is left as it is. */
export interface PivotOptions {
  method: PivotMethod;
  ransac: RansacSettings;
  iterative: IterativeSettings;
  /** Monte-Carlo samples of the predicted calibration error; none when null. */
  predict_samples: number | null;
  predict_seed: number | null;
}

const isObj = (v: unknown): v is Record<string, unknown> => !!v && typeof v === 'object' && !Array.isArray(v);
const num = (v: unknown): number | null => (typeof v === 'number' && Number.isFinite(v) ? v : null);

/** The pivot options the params hold, defaults where they say nothing. */
export function readPivotOptions(params: Record<string, unknown>): PivotOptions {
  const method = PIVOT_METHODS.includes(params.method as PivotMethod) ? (params.method as PivotMethod) : 'algebraic';
  return {
    method,
    ransac: { ...RANSAC_DEFAULTS, ...(isObj(params.ransac) ? (params.ransac as Partial<RansacSettings>) : {}) },
    iterative: { ...ITERATIVE_DEFAULTS, ...(isObj(params.iterative) ? (params.iterative as Partial<IterativeSettings>) : {}) },
    predict_samples: num(params.predict_samples),
    predict_seed: num(params.predict_seed),
  };
}

/**
 * The params with the pivot options written in: `method`, the settings object
 * of that method only (the server refuses another method's settings with 422),
 * and `predict_samples` / `predict_seed` when set. Other keys are kept.
 */
export function applyPivotOptions(params: Record<string, unknown>, o: PivotOptions): PivotParams & Record<string, unknown> {
  const { method: _m, ransac: _r, iterative: _i, predict_samples: _s, predict_seed: _d, ...rest } = params;
  const out: Record<string, unknown> = { ...rest, method: o.method };
  if (o.method === 'ransac') out.ransac = { ...o.ransac };
  if (o.method === 'iterative') out.iterative = { ...o.iterative };
  if (o.predict_samples != null) out.predict_samples = o.predict_samples;
  if (o.predict_samples != null && o.predict_seed != null) out.predict_seed = o.predict_seed;
  return out as PivotParams & Record<string, unknown>;
}

// ---- spin_calibration: the tip, none, from a pivot job, or given ----

/** Where the spin calibration's tip comes from: none, a pivot_calibration job's result, or given (tool frame, mm). */
export type SpinTipSource = 'none' | 'pivot_job' | 'tip';
export const SPIN_TIP_SOURCES: readonly SpinTipSource[] = ['none', 'pivot_job', 'tip'];
export const SPIN_TIP_SOURCE_LABEL: Record<SpinTipSource, string> = {
  none: 'none (the axis only)',
  pivot_job: 'from a pivot calibration job',
  tip: 'given (tool frame, mm)',
};

/** What the spin form edits of the params; the rest (session, tool, …) is left as it is. */
export interface SpinOptions {
  source: SpinTipSource;
  /** The pivot_calibration job, when the source is `pivot_job` (none chosen yet: null, and nothing is sent). */
  pivot_job: number | null;
  /** The given tip, when the source is `tip`. */
  tip: Vec3;
}

const isVec3 = (v: unknown): v is Vec3 => Array.isArray(v) && v.length === 3 && v.every((x) => typeof x === 'number' && Number.isFinite(x));

/** The spin options the params hold: a `pivot_job` id first, else a `tip`, else none. */
export function readSpinOptions(params: Record<string, unknown>): SpinOptions {
  const job = Number.isInteger(params.pivot_job) ? (params.pivot_job as number) : null;
  const tip: Vec3 = isVec3(params.tip) ? [...params.tip] : [0, 0, 0];
  const source: SpinTipSource = job != null ? 'pivot_job' : isVec3(params.tip) ? 'tip' : 'none';
  return { source, pivot_job: job, tip };
}

/**
 * The params with the spin options written in: only one of `tip` and
 * `pivot_job` (the server refuses both), none for `none`. Other keys are kept.
 */
export function applySpinOptions(params: Record<string, unknown>, o: SpinOptions): SpinCalibrationParams & Record<string, unknown> {
  const { tip: _t, pivot_job: _j, ...rest } = params;
  const out: Record<string, unknown> = { ...rest };
  if (o.source === 'pivot_job' && o.pivot_job != null) out.pivot_job = o.pivot_job;
  if (o.source === 'tip') out.tip = [...o.tip];
  return out as SpinCalibrationParams & Record<string, unknown>;
}

/** The pivot_calibration jobs to offer for a spin's tip: the session's newest first, then the others, newest first. */
export function orderPivotJobs<J extends { id: number; params: Record<string, unknown> }>(jobs: readonly J[], session?: unknown): J[] {
  const same = (j: J) => session != null && j.params.session === session;
  return jobs.slice().sort((a, b) => Number(same(b)) - Number(same(a)) || b.id - a.id);
}
