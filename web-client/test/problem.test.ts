import { describe, expect, it } from 'vitest';
import { mapFieldErrors, parseProblem } from '../src/lib/problem';

const problem422 = JSON.stringify({
  type: 'urn:trackerr:problem:validation',
  title: 'Unprocessable Content',
  status: 422,
  detail: 'the request has invalid fields',
  errors: [
    { field: 'name', message: 'must match [A-Za-z0-9._-]{1,64}' },
    { field: 'markers[2].normal', message: 'must not be zero' },
    { field: 'params.session', message: 'no session 99' },
  ],
});

describe('parseProblem', () => {
  it('reads a problem+json body', () => {
    const p = parseProblem(422, 'application/problem+json', problem422);
    expect(p.status).toBe(422);
    expect(p.title).toBe('Unprocessable Content');
    expect(p.errors).toHaveLength(3);
  });
  it('falls back for plain text and broken JSON', () => {
    expect(parseProblem(502, 'text/plain', 'Bad gateway\n')).toMatchObject({ status: 502, detail: 'Bad gateway' });
    expect(parseProblem(400, 'application/json', '{oops')).toMatchObject({ status: 400, title: 'Bad Request' });
  });
  it('drops an empty errors list and coerces odd fields', () => {
    const p = parseProblem(409, 'application/problem+json', '{"title":"Conflict","status":409,"detail":"taken","errors":[]}');
    expect(p.errors).toBeUndefined();
    const q = parseProblem(422, 'application/problem+json', '{"errors":[{"field":3,"message":null}]}');
    expect(q.errors).toEqual([{ field: '3', message: '' }]);
  });
});

describe('mapFieldErrors', () => {
  const p = parseProblem(422, 'application/problem+json', problem422);
  it('puts errors at the matching form fields by their root', () => {
    const m = mapFieldErrors(p, ['name', 'markers', 'session']);
    expect(m.byField.name).toEqual(['must match [A-Za-z0-9._-]{1,64}']);
    expect(m.byField.markers).toEqual(['markers[2].normal: must not be zero']);
    expect(m.byField.session).toEqual(['params.session: no session 99']);
    expect(m.general).toEqual([]);
  });
  it('sends unknown fields to general, or to the fallback field', () => {
    expect(mapFieldErrors(p, ['name']).general).toEqual(['markers[2].normal: must not be zero', 'params.session: no session 99']);
    const f = mapFieldErrors(p, ['name', 'file'], {}, 'file');
    expect(f.byField.file).toHaveLength(2);
    expect(f.general).toEqual([]);
  });
  it('honours aliases', () => {
    const up = parseProblem(422, 'application/problem+json', JSON.stringify({ title: 'x', status: 422, detail: 'd', errors: [{ field: 'body', message: 'ragged row 4' }] }));
    expect(mapFieldErrors(up, ['file', 'tool'], { body: 'file' }).byField.file).toEqual(['body: ragged row 4']);
  });
  it('uses the detail when there are no field errors', () => {
    const q = parseProblem(409, 'application/problem+json', '{"title":"Conflict","status":409,"detail":"tracker certus-1 exists"}');
    expect(mapFieldErrors(q, ['name'])).toEqual({ byField: {}, general: ['Conflict: tracker certus-1 exists'] });
  });
});

describe('upload and .rom field errors', () => {
  const fields = ['file', 'tool', 'format', 'columns', 'ndi_tool', 'transform', 'relative_to', 'frame_rate_hz'];
  it('puts the per-format parameters at their inputs and the rest at the file', () => {
    const p = parseProblem(
      422,
      'application/problem+json',
      JSON.stringify({
        title: 'Unprocessable Content',
        status: 422,
        detail: 'the session cannot be read',
        errors: [
          { field: 'transform', message: 'no transform StylusToTracker; the file has ProbeToTracker, ReferenceToTracker' },
          { field: 'ndi_tool', message: 'the file has Port 1, Port 2' },
          { field: 'row 4', message: 'ragged' },
        ],
      }),
    );
    const m = mapFieldErrors(p, fields, { body: 'file' }, 'file');
    expect(m.byField.transform).toEqual(['no transform StylusToTracker; the file has ProbeToTracker, ReferenceToTracker']);
    expect(m.byField.ndi_tool).toEqual(['the file has Port 1, Port 2']);
    expect(m.byField.file).toEqual(['row 4: ragged']);
  });
  it('puts .rom byte offsets at the file and the name at the name', () => {
    const p = parseProblem(
      422,
      'application/problem+json',
      JSON.stringify({ title: 'x', status: 422, detail: 'd', errors: [{ field: 'byte 4', message: 'bad magic' }, { field: 'name', message: 'taken' }, { field: 'markers', message: 'collinear' }] }),
    );
    const m = mapFieldErrors(p, ['file', 'name'], { body: 'file' }, 'file');
    expect(m.byField).toEqual({ file: ['byte 4: bad magic', 'markers: collinear'], name: ['taken'] });
  });
});
