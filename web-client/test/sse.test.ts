import { describe, expect, it } from 'vitest';
import { createSseParser, isFinal, jobUpdateFromEvent, type SseEvent } from '../src/lib/sse';

function parse(chunks: string[]): SseEvent[] {
  const out: SseEvent[] = [];
  const push = createSseParser((e) => out.push(e));
  chunks.forEach(push);
  return out;
}

describe('SSE parser', () => {
  it('parses named events with JSON data', () => {
    const ev = parse(['event: progress\ndata: {"progress":0.25,"stage":"registering"}\n\n']);
    expect(ev).toEqual([{ event: 'progress', data: '{"progress":0.25,"stage":"registering"}' }]);
  });
  it('joins multi-line data, skips comments, keeps ids, defaults to message', () => {
    const ev = parse([': keep-alive\n', 'id: 7\ndata: a\ndata: b\n\n']);
    expect(ev).toEqual([{ event: 'message', data: 'a\nb', id: '7' }]);
  });
  it('handles events split across chunks, and CRLF split between chunks', () => {
    const ev = parse(['event: prog', 'ress\r\ndata: 0.5\r', '\n\r\n', 'data: 1\n', '\n']);
    expect(ev).toEqual([
      { event: 'progress', data: '0.5' },
      { event: 'message', data: '1' },
    ]);
  });
  it('ignores an event without data', () => {
    expect(parse(['event: ping\n\n'])).toEqual([]);
  });
});

describe('jobUpdateFromEvent', () => {
  it('reads progress objects', () => {
    expect(jobUpdateFromEvent({ event: 'progress', data: '{"progress":0.4,"stage":"fitting"}' })).toEqual({ progress: 0.4, stage: 'fitting' });
  });
  it('reads a whole job as the final status', () => {
    const u = jobUpdateFromEvent({ event: 'status', data: '{"id":3,"status":"succeeded","progress":1,"kind":"pivot_calibration"}' });
    expect(u?.status).toBe('succeeded');
    expect(u?.progress).toBe(1);
    expect(u?.job?.id).toBe(3);
  });
  it('reads bare numbers (percentages too) and status-named events', () => {
    expect(jobUpdateFromEvent({ event: 'message', data: '0.3' })).toEqual({ progress: 0.3 });
    expect(jobUpdateFromEvent({ event: 'progress', data: '75' })).toEqual({ progress: 0.75 });
    expect(jobUpdateFromEvent({ event: 'failed', data: '{"error":{"title":"cannot calibrate","detail":"ill-conditioned"}}' })).toEqual({
      status: 'failed',
      error: { title: 'cannot calibrate', detail: 'ill-conditioned' },
    });
    expect(jobUpdateFromEvent({ event: 'message', data: 'succeeded' })).toEqual({ status: 'succeeded', progress: 1 });
  });
  it('returns null for unrelated events', () => {
    expect(jobUpdateFromEvent({ event: 'message', data: '{"hello":1}' })).toBeNull();
  });
  it('knows the final statuses', () => {
    expect(['succeeded', 'failed', 'cancelled'].every(isFinal)).toBe(true);
    expect(isFinal('running')).toBe(false);
  });
});
