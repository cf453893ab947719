// Wire types of docs/api.md that the client relies on. Routes and request bodies
// are also generated from the server's OpenAPI document into schema.d.ts
// (`npm run gen-types`); most job results are free-form JSON there, so their
// shapes live here, every field the paper's figures need optional where
// docs/api.md leaves it open (pivot_calibration's comes from the spec).

export type Vec3 = [number, number, number];
export type Mat3 = [Vec3, Vec3, Vec3];

import type { components } from './schema';
import { JOB_KINDS } from './kinds';

export { JOB_KINDS };
type Schemas = components['schemas'];

// From the server's OpenAPI document (regenerate with `npm run gen-types`).
export type FieldError = Schemas['FieldError'];
export type Problem = Schemas['Problem'];
export type Tracker = Schemas['Tracker'];
export type NewTracker = Schemas['NewTracker'];
/** The metadata of an NDI `.rom` tool definition. */
export type NdiToolInfo = Schemas['NdiToolInfo'];
/** A reference to an error model: `{model_id}`, `{builtin}` or `{inline}`, each with an optional `label`. */
export type ModelRef = Schemas['ModelRef'];
/** Real time (docs/method.md §6): the predicted error at a tool's targets for a pose and a model. */
export type PredictRequest = Schemas['PredictRequest'];
export type PredictResponse = Schemas['PredictResponse'];
/** Real time (docs/method.md §3.8): one frame, here a reported pose, corrected under a tracker's model. */
export type CorrectRequest = Schemas['CorrectRequest'];
export type CorrectResponse = Schemas['CorrectResponse'];
/** One target's prediction: bias, covariance, expected RMS. */
export type TargetError = Schemas['TargetError'];

// Hand-written below: tuples where the spec says number[], and the routes
// the spec does not have yet (sessions, models, jobs and their results).

export interface Marker {
  id: string;
  position: Vec3;
  normal?: Vec3 | null;
}

export interface Tool {
  name: string;
  description?: string | null;
  units?: string | null;
  markers: Marker[];
  faulty_markers?: Marker[];
  tip?: Vec3 | null;
  targets?: Record<string, Vec3>;
  builtin?: boolean;
  /** Largest angle between a marker's normal and its line of sight at which the marker is seen, degrees. */
  max_marker_angle_deg?: number | null;
  /** Set for tools made from an NDI `.rom` file. */
  ndi?: NdiToolInfo | null;
  /** The unit shaft axis in the tool frame, from the tip towards the tool origin (a `spin_calibration` result's). */
  shaft_axis?: Vec3 | null;
}

export interface Stat {
  min: number;
  max: number;
  mean: number;
  sd?: number | null;
  count?: number;
}

/** The session statistics of the paper's Tables 1 and 2, then the tracker's own per-frame RMS error (NDI CSV). */
export const STAT_KEYS = ['x', 'y', 'z', 'theta', 'phi', 'speed', 'tracker_rms'] as const;
export type StatKey = (typeof STAT_KEYS)[number];

export interface Session {
  id: number;
  tracker: string;
  tool: string;
  kind: 'markers' | 'poses';
  format?: string;
  frames: number;
  markers?: number;
  frame_rate_hz?: number | null;
  seen_fraction?: number | null;
  sha256?: string;
  created_at?: string;
  marker_ids?: string[];
  ignored_labels?: string[];
  stats?: Partial<Record<StatKey, Stat | null>>;
}

export interface PoseFrame {
  t: number;
  matrix: number[][];
}
export interface MarkerFrame {
  t: number;
  positions: (Vec3 | null)[];
}
export type SessionFrames =
  | { kind: 'poses'; frame_rate_hz?: number; frames: PoseFrame[] }
  | { kind: 'markers'; frame_rate_hz?: number; markers: string[]; frames: MarkerFrame[] };

export interface PolyTerm {
  theta: number;
  phi: number;
}

export interface Systematic {
  kind?: string;
  terms: PolyTerm[];
  coefficients: { x: number[]; y: number[]; z: number[] };
  domain?: { theta: number[]; phi: number[] };
  constant_note?: string;
}

export interface RandomPart {
  kind: 'normal' | string;
  /** 3×3, mm². */
  covariance: number[][];
}

export interface ErrorModel {
  name?: string | null;
  description?: string | null;
  units?: unknown;
  systematic?: Systematic | null;
  random?: RandomPart | null;
}

export interface StoredModel {
  id: number;
  version: number;
  tracker: string;
  created_at: string;
  source?: unknown;
  model: ErrorModel;
}

export type JobKind = (typeof JOB_KINDS)[number];

export type JobStatus = 'queued' | 'running' | 'succeeded' | 'failed' | 'cancelled';
export const FINAL_STATUSES: readonly JobStatus[] = ['succeeded', 'failed', 'cancelled'];

export interface Job {
  id: number;
  kind: JobKind | string;
  status: JobStatus;
  progress: number;
  stage?: string | null;
  params: Record<string, unknown>;
  created_at: string;
  started_at?: string | null;
  finished_at?: string | null;
  error?: { title: string; detail: string } | null;
}

// ---- job results (docs/api.md, Jobs table) ----

/**
 * Result of `pivot_calibration`, as the OpenAPI document describes it: the tip
 * and divot, every pose's residual (`residuals_mm`, outliers included), the
 * inliers and outliers, the motion check, and the error the tracker's model
 * predicts (or why not).
 */
export type PivotResult = Schemas['PivotCalibrationResult'];
export type PivotMethod = Schemas['PivotMethodName'];
export type RansacSettings = Schemas['RansacSettings'];
export type IterativeSettings = Schemas['IterativeSettings'];
export type PivotMotion = Schemas['PivotMotion'];
export type PredictedCalibrationError = Schemas['PredictedCalibrationError'];
export type MonteCarloCalibrationError = Schemas['MonteCarloCalibrationError'];
/** Params of `pivot_calibration`. */
export type PivotParams = Schemas['PivotCalibrationParams'];

export type SpinCalibrationParams = Schemas['SpinCalibrationParams'];
export type SpinCalibrationResult = Schemas['SpinCalibrationResult'];

export interface LooSample {
  theta: number;
  phi: number;
  error: Vec3;
}

export interface FitResult {
  model_id?: number;
  version?: number;
  activated?: boolean;
  model?: ErrorModel;
  diagnostics?: {
    method?: string;
    reference?: string;
    /** A count in the server's FitDiagnostics; an array of samples in older drafts. */
    samples?: number | LooSample[];
    /** At most 2000 leave-one-out samples for Fig. 7. */
    loo_samples?: LooSample[];
    frames_used?: number;
    residual_rms_mm?: { x: number; y: number; z: number };
    correlations?: Record<string, { x: number | null; y: number | null; z: number | null } | null>;
    random?: { frames_used?: number; sigma_mm?: { x: number; y: number; z: number }; worst_condition?: number };
    notes?: string[];
  };
}

/** The Fig. 7 samples of a fit result, wherever the server put them. */
export function looSamples(r: FitResult): LooSample[] | undefined {
  const d = r.diagnostics;
  if (Array.isArray(d?.loo_samples)) return d.loo_samples;
  if (Array.isArray(d?.samples)) return d.samples;
  return undefined;
}

export interface VisibilityResult {
  visible_counts: number[];
  measured_e_cal_mm: number[];
  corrected_e_cal_mm?: number[] | null;
  models?: { label: string; e_cal_mm: number[]; rms_difference_to_measured_mm?: number }[];
  frames_used?: number;
  masking_order?: string[];
  mean_angle_deg?: number[];
  pseudo_gold_standard_tip?: Vec3;
}

export interface Summary {
  mean: number;
  median?: number;
  sd?: number;
}

export interface CalibrationResult {
  models: {
    label: string;
    pts_rms_mm: Summary;
    e_cal_mm: Summary;
    /** Pearson r of PTS RMS and E_cal over the repeats; `null` where undefined (see the reason). */
    corr_pts_ecal?: number | null;
    /** Why `corr_pts_ecal` is `null` (e.g. one repeat, zero variance); `null` when it is defined. */
    corr_pts_ecal_undefined?: string | null;
    /** Per-repeat `[pts_rms_mm, e_cal_mm]` pairs (the server's first ≤ N repeats), or objects. */
    samples?: ([number, number] | { pts_rms_mm: number; e_cal_mm: number })[];
    pts_rms_samples_mm?: number[];
    e_cal_samples_mm?: number[];
  }[];
}

export interface LaparoscopeRow {
  collar: string;
  model: string;
  obscured: number;
  rms_projected_error_mm: number;
}

export interface LaparoscopeResult {
  rows: LaparoscopeRow[];
  distance_sweep?: unknown;
}

export interface Claim {
  id: string;
  claim: string;
  paper: unknown;
  measured: unknown;
  holds: boolean;
  /** The same numbers, machine-readable. */
  figures?: unknown;
}

export interface ReproduceResult {
  quick?: boolean;
  seed?: number;
  sizes?: { quick_changes?: string } & Record<string, unknown>;
  claims: Claim[];
}
