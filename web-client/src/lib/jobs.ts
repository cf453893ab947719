// Parameters prefilled per job kind (docs/api.md, Jobs), from what the user was
// looking at: a tracker, a session, a tool.
import type { JobKind } from '../api/types';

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
  reference_body: 'Refine a tool geometry from a session (§5.2.1).',
  fit_error_model: 'Fit the two-component error model of a tracker (§5.3–5.5); optionally activate it.',
  synthesize_session: 'Simulate a session of a tool on a tracker with a known error model.',
  simulate_calibration: 'Monte-Carlo pivot calibrations: PTS against E_cal (Fig. 13).',
  simulate_visibility: 'E_cal as markers are masked, with and without correction (Figs 11–12).',
  simulate_laparoscope: 'Laparoscope collars: projected target error vs obscured IREDs (Figs 16–17).',
  validate_estimation: 'Check that the estimation recovers a known model (Table 4).',
  reproduce_paper: "Run the paper's experiments R1–R7 and print the claim table.",
};
