import { describe, expect, it } from 'vitest';
import { JOB_KINDS } from '../src/api/types';
import {
  applyPivotOptions,
  applySpinOptions,
  defaultParams,
  ITERATIVE_DEFAULTS,
  KIND_HELP,
  orderPivotJobs,
  PIVOT_METHODS,
  RANSAC_DEFAULTS,
  readPivotOptions,
  readSpinOptions,
} from '../src/lib/jobs';
import { parseHash, href } from '../src/router';
import spec from '../../docs/openapi.json';

describe('job kinds', () => {
  it('are the kinds of the OpenAPI document (regenerate with `npm run gen-types`)', () => {
    const inSpec = spec.components.schemas.NewJob.oneOf.map((b) => b.properties.kind.enum[0]);
    expect([...JOB_KINDS]).toEqual(inSpec);
  });
});

describe('job parameter templates', () => {
  it('has a template and help for every kind of docs/api.md', () => {
    for (const k of JOB_KINDS) {
      expect(defaultParams(k)).toBeTypeOf('object');
      expect(KIND_HELP[k]).toBeTruthy();
    }
  });
  it('prefills from the context', () => {
    expect(defaultParams('pivot_calibration', { session: 7 })).toEqual({ session: 7 });
    expect(defaultParams('fit_error_model', { tracker: 'c1', session: 3 })).toMatchObject({ tracker: 'c1', random_session: 3, systematic_session: 3 });
    expect(defaultParams('simulate_calibration')).toMatchObject({ n_poses: 100, repeats: 1000, seed: 1 });
  });
  it('keeps every randomised job seeded', () => {
    for (const k of ['synthesize_session', 'simulate_calibration', 'simulate_visibility', 'simulate_laparoscope', 'validate_estimation', 'reproduce_paper'] as const) {
      expect(defaultParams(k)).toHaveProperty('seed');
    }
  });
});

describe('pivot_calibration options', () => {
  it('offers the methods of the OpenAPI document, with its default settings', () => {
    expect([...PIVOT_METHODS]).toEqual(spec.components.schemas.PivotMethodName.enum);
    const props = (name: 'RansacSettings' | 'IterativeSettings') =>
      Object.fromEntries(Object.entries(spec.components.schemas[name].properties).map(([k, v]) => [k, (v as { default?: unknown }).default]));
    expect(RANSAC_DEFAULTS).toEqual(props('RansacSettings'));
    expect(ITERATIVE_DEFAULTS).toEqual(props('IterativeSettings'));
  });
  it('reads the options from the params, defaults where they say nothing', () => {
    expect(readPivotOptions({ session: 3 })).toEqual({ method: 'algebraic', ransac: RANSAC_DEFAULTS, iterative: ITERATIVE_DEFAULTS, predict_samples: null, predict_seed: null });
    const o = readPivotOptions({ session: 3, method: 'ransac', ransac: { threshold_mm: 1.5 }, predict_samples: 200, predict_seed: 9 });
    expect(o).toMatchObject({ method: 'ransac', ransac: { ...RANSAC_DEFAULTS, threshold_mm: 1.5 }, predict_samples: 200, predict_seed: 9 });
    expect(readPivotOptions({ method: 'nonsense' }).method).toBe('algebraic');
  });
  it("writes only the chosen method's settings, keeping the other params", () => {
    const base = readPivotOptions({});
    const p = { session: 3, tool: 'ptr', ransac: { iterations: 50 }, iterative: { k_sigma: 2 } };
    expect(applyPivotOptions(p, { ...base, method: 'iterative', iterative: { k_sigma: 2.5, max_iterations: 10 } })).toEqual({
      session: 3,
      tool: 'ptr',
      method: 'iterative',
      iterative: { k_sigma: 2.5, max_iterations: 10 },
    });
    const ransac = applyPivotOptions(p, { ...base, method: 'ransac', ransac: { ...RANSAC_DEFAULTS, seed: 4, early_exit: true } });
    expect(ransac).toEqual({ session: 3, tool: 'ptr', method: 'ransac', ransac: { ...RANSAC_DEFAULTS, seed: 4, early_exit: true } });
    expect(applyPivotOptions(p, { ...base, method: 'sphere' })).toEqual({ session: 3, tool: 'ptr', method: 'sphere' });
  });
  it('sends predict_samples when set, and predict_seed only with it', () => {
    const base = readPivotOptions({});
    expect(applyPivotOptions({ session: 1 }, { ...base, predict_samples: 500, predict_seed: 7 })).toEqual({ session: 1, method: 'algebraic', predict_samples: 500, predict_seed: 7 });
    expect(applyPivotOptions({ session: 1, predict_samples: 5, predict_seed: 7 }, { ...base, predict_seed: 7 })).toEqual({ session: 1, method: 'algebraic' });
  });
});

describe('spin_calibration tip', () => {
  it('prefills the session and tool, no tip', () => {
    expect(defaultParams('spin_calibration', { session: 4, tool: 'ptr' })).toEqual({ session: 4, tool: 'ptr' });
  });
  it('reads the source from the params: a pivot job first, then a tip, else none', () => {
    expect(readSpinOptions({ session: 1 })).toEqual({ source: 'none', pivot_job: null, tip: [0, 0, 0] });
    expect(readSpinOptions({ session: 1, tip: [1, -130, 2] })).toEqual({ source: 'tip', pivot_job: null, tip: [1, -130, 2] });
    expect(readSpinOptions({ session: 1, pivot_job: 7 })).toMatchObject({ source: 'pivot_job', pivot_job: 7 });
    expect(readSpinOptions({ tip: [1, 2], pivot_job: 'x' }).source).toBe('none');
  });
  it('writes only one of tip and pivot_job, keeping the other params', () => {
    const p = { session: 3, tool: 'ptr', tip: [0, 1, 2], pivot_job: 9 };
    expect(applySpinOptions(p, { source: 'none', pivot_job: 9, tip: [0, 1, 2] })).toEqual({ session: 3, tool: 'ptr' });
    expect(applySpinOptions(p, { source: 'pivot_job', pivot_job: 5, tip: [0, 1, 2] })).toEqual({ session: 3, tool: 'ptr', pivot_job: 5 });
    expect(applySpinOptions(p, { source: 'tip', pivot_job: 5, tip: [4, -130, 0] })).toEqual({ session: 3, tool: 'ptr', tip: [4, -130, 0] });
    // A pivot job not chosen yet sends neither.
    expect(applySpinOptions(p, { source: 'pivot_job', pivot_job: null, tip: [0, 0, 0] })).toEqual({ session: 3, tool: 'ptr' });
  });
  it("offers the session's pivot jobs first, newest first", () => {
    const jobs = [1, 2, 3, 4].map((id) => ({ id, params: { session: id % 2 ? 10 : 20 } }));
    expect(orderPivotJobs(jobs, 10).map((j) => j.id)).toEqual([3, 1, 4, 2]);
    expect(orderPivotJobs(jobs).map((j) => j.id)).toEqual([4, 3, 2, 1]);
  });
});

describe('hash routes', () => {
  it('round-trips', () => {
    const h = href('jobs', [], { kind: 'pivot_calibration', session: 4 });
    expect(h).toBe('#/jobs?kind=pivot_calibration&session=4');
    const r = parseHash(h);
    expect(r.page).toBe('jobs');
    expect(r.query.get('session')).toBe('4');
    expect(parseHash('#/trackers/certus%201')).toMatchObject({ page: 'trackers', args: ['certus 1'] });
    expect(parseHash('').page).toBe('trackers');
  });
});
