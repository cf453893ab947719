import { describe, expect, it } from 'vitest';
import { JOB_KINDS } from '../src/api/types';
import { defaultParams, KIND_HELP } from '../src/lib/jobs';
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
