import { describe, expect, it } from 'vitest';
import { contentTypeFor, FORMATS, guessFormat, uploadPath } from '../src/lib/formats';

describe('formats', () => {
  it('sends each format with its content type', () => {
    expect(contentTypeFor('json')).toBe('application/json');
    expect(contentTypeFor('csv-long')).toBe('text/csv');
    expect(contentTypeFor('csv-wide')).toBe('text/csv');
    expect(contentTypeFor('csv-poses')).toBe('text/csv');
    expect(contentTypeFor('c3d')).toBe('application/octet-stream');
    expect(contentTypeFor('n3d')).toBe('application/octet-stream');
    expect(FORMATS).toHaveLength(6);
  });
  it('guesses from the name and the CSV header', () => {
    expect(guessFormat('a.JSON')).toBe('json');
    expect(guessFormat('trial.c3d')).toBe('c3d');
    expect(guessFormat('probe.n3d')).toBe('n3d');
    expect(guessFormat('x.csv', 'frame,time,marker,x,y,z\n0,0,P1,1,2,3')).toBe('csv-long');
    expect(guessFormat('x.csv', 'frame,time,m00,m01,m02,m03,m10,m11,m12,m13,m20,m21,m22,m23,m30,m31,m32,m33\n')).toBe('csv-poses');
    expect(guessFormat('x.csv', '\uFEFFframe,time,P1_x,P1_y,P1_z\r\n')).toBe('csv-wide');
    expect(guessFormat('x.csv', 'a,b')).toBeNull();
    expect(guessFormat('upload', '{"kind":"poses"}')).toBe('json');
    expect(guessFormat('data.bin')).toBeNull();
  });
  it('builds the upload path', () => {
    expect(uploadPath('certus 1', 'composite', 'csv-poses')).toBe('/trackers/certus%201/sessions?tool=composite&format=csv-poses');
    expect(uploadPath('t', 'p', 'json', 30)).toBe('/trackers/t/sessions?tool=p&format=json&frame_rate_hz=30');
    expect(uploadPath('t', 'p', 'json', NaN)).toBe('/trackers/t/sessions?tool=p&format=json');
  });
});
