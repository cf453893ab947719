import { describe, expect, it } from 'vitest';
import type { operations } from '../src/api/schema';
import {
  checkUploadOptions,
  contentTypeFor,
  csvVendor,
  FORMAT_LABELS,
  FORMAT_PARAMS,
  FORMATS,
  guessFormat,
  isFormat,
  PARAM_INFO,
  REQUIRED_PARAMS,
  romToolName,
  romToolPath,
  takesParam,
  TOOL_NAME,
  UPLOAD_PARAMS,
  uploadPath,
  uploadQuery,
} from '../src/lib/formats';
import type { Format, UploadParam } from '../src/lib/formats';

type UploadQuery = NonNullable<operations['upload_session']['parameters']['query']>;
type SpecFormat = NonNullable<UploadQuery['format']>;
type SpecParam = Exclude<keyof UploadQuery, 'tool' | 'format'>;
// Compile-time: the format and parameter lists are exactly the spec's.
const formatsFit: [Format] extends [SpecFormat] ? ([SpecFormat] extends [Format] ? true : false) : false = true;
const paramsFit: [UploadParam] extends [SpecParam] ? ([SpecParam] extends [UploadParam] ? true : false) : false = true;

describe('format table', () => {
  it('has the spec formats and parameters', () => {
    expect(formatsFit && paramsFit).toBe(true);
    expect(FORMATS).toEqual(['json', 'csv-long', 'csv-wide', 'csv-poses', 'c3d', 'n3d', 'ndi-csv', 'plus', 'optitrack', 'vicon']);
    for (const f of FORMATS) {
      expect(isFormat(f)).toBe(true);
      expect(FORMAT_LABELS[f]).toBeTruthy();
    }
    expect(isFormat('rom')).toBe(false);
  });
  it('sends each format with its content type', () => {
    const expected: Record<Format, string> = {
      json: 'application/json',
      'csv-long': 'text/csv',
      'csv-wide': 'text/csv',
      'csv-poses': 'text/csv',
      'ndi-csv': 'text/csv',
      optitrack: 'text/csv',
      vicon: 'text/csv',
      c3d: 'application/octet-stream',
      n3d: 'application/octet-stream',
      plus: 'application/octet-stream',
    };
    for (const f of FORMATS) expect(contentTypeFor(f), f).toBe(expected[f]);
  });
  it('knows which parameters each format takes', () => {
    const takers = (p: UploadParam) => FORMATS.filter((f) => takesParam(f, p));
    expect(takers('columns')).toEqual(['n3d', 'ndi-csv']);
    expect(takers('ndi_tool')).toEqual(['ndi-csv']);
    expect(takers('transform')).toEqual(['plus']);
    expect(takers('relative_to')).toEqual(['plus']);
    expect(takers('frame_rate_hz')).toEqual([...FORMATS]);
    expect(REQUIRED_PARAMS.plus).toEqual(['transform']);
    for (const f of FORMATS) for (const p of FORMAT_PARAMS[f]) expect(UPLOAD_PARAMS).toContain(p);
    expect(PARAM_INFO.transform.placeholder).toBe('StylusToTracker');
    expect(PARAM_INFO.relative_to.placeholder).toBe('Reference');
    expect(PARAM_INFO.frame_rate_hz.hint('ndi-csv')).toMatch(/60 Hz/);
    expect(PARAM_INFO.frame_rate_hz.hint('csv-poses')).not.toMatch(/60 Hz/);
  });
});

describe('guessFormat', () => {
  it('guesses from the name and the CSV header (the old formats)', () => {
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
  it('knows PLUS sequence files by their endings', () => {
    expect(guessFormat('TrackedImageSequence.mha')).toBe('plus');
    expect(guessFormat('seq.MHD', 'ObjectType = Image\n')).toBe('plus');
    expect(guessFormat('seq.nrrd')).toBe('plus');
    expect(guessFormat('seq', 'NRRD0004\n# Complete NRRD file format specification')).toBe('plus');
    expect(guessFormat('seq.raw', 'ObjectType = Image\nNDims = 3\n')).toBe('plus');
  });
  it('knows the vendor CSV exports by their first line', () => {
    expect(guessFormat('track.csv', '#Tools,1\nPort 1,...')).toBe('ndi-csv');
    expect(guessFormat('track.txt', '\uFEFF#Tools,2\r\n')).toBe('ndi-csv');
    expect(guessFormat('take.csv', 'Format Version,1.23,Take Name,Take 001,Capture Frame Rate,120\n')).toBe('optitrack');
    expect(guessFormat('take.csv', '"Format Version","1.23"\n')).toBe('optitrack');
    expect(guessFormat('trial.csv', 'Trajectories\r\n100\r\n,,Subject:LASI\r\n')).toBe('vicon');
    expect(guessFormat('trial.csv', 'Devices\n1000\n')).toBe('vicon');
    expect(guessFormat('export', 'trajectories\n')).toBe('vicon');
    // A vendor first line wins over the layout checks; a plain header is still a layout.
    expect(guessFormat('x.csv', 'frame,time,marker,x,y,z')).toBe('csv-long');
    expect(csvVendor('frame,time,m00')).toBeNull();
    expect(csvVendor('Format Versions')).toBe('optitrack');
    expect(csvVendor('')).toBeNull();
  });
  it('keeps the extension first', () => {
    expect(guessFormat('a.json', '#Tools,1')).toBe('json');
    expect(guessFormat('a.n3d', 'Trajectories')).toBe('n3d');
  });
});

describe('uploadPath', () => {
  it('builds the upload path with the frame rate', () => {
    expect(uploadPath('certus 1', 'composite', 'csv-poses')).toBe('/trackers/certus%201/sessions?tool=composite&format=csv-poses');
    expect(uploadPath('t', 'p', 'json', { frame_rate_hz: 30 })).toBe('/trackers/t/sessions?tool=p&format=json&frame_rate_hz=30');
    expect(uploadPath('t', 'p', 'json', { frame_rate_hz: NaN })).toBe('/trackers/t/sessions?tool=p&format=json');
    expect(uploadPath('t', 'p', 'json', { frame_rate_hz: ' 120 ' })).toBe('/trackers/t/sessions?tool=p&format=json&frame_rate_hz=120');
    expect(uploadPath('t', 'p', 'json', { frame_rate_hz: '' })).toBe('/trackers/t/sessions?tool=p&format=json');
  });
  const all = { columns: '1, 2,3', ndi_tool: 'Port 1', transform: 'StylusToTracker', relative_to: 'Reference', frame_rate_hz: 60 };
  it('sends only the parameters the format takes', () => {
    const q = (f: Format) => [...new URLSearchParams(uploadPath('t', 'p', f, all).split('?')[1]).keys()].filter((k) => k !== 'tool' && k !== 'format');
    for (const f of FORMATS) expect(q(f), f).toEqual(FORMAT_PARAMS[f]);
    expect(uploadPath('t', 'p', 'plus', all)).toBe('/trackers/t/sessions?tool=p&format=plus&transform=StylusToTracker&relative_to=Reference&frame_rate_hz=60');
    expect(uploadPath('t', 'p', 'ndi-csv', all)).toBe('/trackers/t/sessions?tool=p&format=ndi-csv&columns=1%2C2%2C3&ndi_tool=Port+1&frame_rate_hz=60');
    expect(uploadPath('t', 'p', 'n3d', all)).toBe('/trackers/t/sessions?tool=p&format=n3d&columns=1%2C2%2C3&frame_rate_hz=60');
    expect(uploadPath('t', 'p', 'optitrack', all)).toBe('/trackers/t/sessions?tool=p&format=optitrack&frame_rate_hz=60');
  });
  it('drops empty and missing values', () => {
    expect(uploadQuery('plus', { transform: '  ', relative_to: null, frame_rate_hz: undefined })).toEqual([]);
    expect(uploadQuery('plus', { transform: ' StylusToTracker ' })).toEqual([['transform', 'StylusToTracker']]);
    expect(uploadQuery('csv-wide', { transform: 'X' })).toEqual([]);
  });
});

describe('checkUploadOptions', () => {
  it('checks marker numbers, the frame rate and lengths of the parameters sent', () => {
    expect(checkUploadOptions('n3d', { columns: '1,2, 3' })).toEqual([]);
    expect(checkUploadOptions('n3d', { columns: '0,1' }).map((e) => e.field)).toEqual(['columns']);
    expect(checkUploadOptions('ndi-csv', { columns: '1;2' }).map((e) => e.field)).toEqual(['columns']);
    expect(checkUploadOptions('json', { columns: 'nonsense' })).toEqual([]); // not sent with json
    expect(checkUploadOptions('json', { frame_rate_hz: '-5' }).map((e) => e.field)).toEqual(['frame_rate_hz']);
    expect(checkUploadOptions('json', { frame_rate_hz: '0' }).map((e) => e.field)).toEqual(['frame_rate_hz']);
    expect(checkUploadOptions('plus', { transform: 'x'.repeat(257) }).map((e) => e.field)).toEqual(['transform']);
    // A missing transform is left to the server, whose 422 lists the names in the file.
    expect(checkUploadOptions('plus', {})).toEqual([]);
  });
});

describe('.rom tools', () => {
  it('names the tool after the file stem, sanitised', () => {
    expect(romToolName('8700340.rom')).toBe('8700340');
    expect(romToolName('My Probe (v2).ROM')).toBe('My-Probe--v2-');
    expect(romToolName('a.b.rom')).toBe('a.b');
    expect(romToolName('C:\\tools\\pointer.rom')).toBe('pointer');
    expect(romToolName('sonde-é.rom')).toBe('sonde--');
    expect(romToolName('.rom')).toBe('.rom');
    expect(romToolName('')).toBe('rom');
    expect(romToolName('x'.repeat(100) + '.rom')).toBe('x'.repeat(64));
    for (const n of ['8700340.rom', 'My Probe (v2).ROM', '', 'ü'.repeat(80)]) expect(TOOL_NAME.test(romToolName(n)), n).toBe(true);
  });
  it('builds the .rom upload URL', () => {
    expect(romToolPath('ndi-8700340')).toBe('/tools?format=rom&name=ndi-8700340');
    expect(romToolPath('a b')).toBe('/tools?format=rom&name=a+b');
  });
});
