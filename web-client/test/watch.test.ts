import { afterEach, describe, expect, it, vi } from 'vitest';
import type { Job } from '../src/api/types';
import { watchJob } from '../src/pages/watch';

const job = (patch: Partial<Job> = {}): Job => ({ id: 5, kind: 'pivot_calibration', status: 'queued', progress: 0, params: {}, created_at: 't', ...patch });
const jsonResponse = (v: unknown, status = 200) => new Response(JSON.stringify(v), { status, headers: { 'Content-Type': 'application/json' } });

afterEach(() => vi.unstubAllGlobals());

function until(cond: () => boolean, ms = 3000): Promise<void> {
  return new Promise((resolve, reject) => {
    const t0 = Date.now();
    const tick = () => (cond() ? resolve() : Date.now() - t0 > ms ? reject(new Error('timeout')) : setTimeout(tick, 5));
    tick();
  });
}

describe('watchJob', () => {
  it('follows the event stream to the final status, then fetches the job once', async () => {
    const sse = 'event: progress\ndata: {"progress":0.5,"stage":"fitting"}\n\nevent: status\ndata: {"status":"succeeded"}\n\n';
    const calls: string[] = [];
    vi.stubGlobal('fetch', async (url: string) => {
      calls.push(url);
      if (url.endsWith('/events')) return new Response(sse, { headers: { 'Content-Type': 'text/event-stream' } });
      return jsonResponse(job({ status: 'succeeded', progress: 1, finished_at: 'now' }));
    });
    const seen: Job[] = [];
    watchJob(job(), (j) => seen.push(j));
    await until(() => seen.some((j) => j.finished_at));
    expect(seen[0]).toMatchObject({ progress: 0.5, stage: 'fitting', status: 'queued' });
    expect(seen.some((j) => j.status === 'succeeded')).toBe(true);
    expect(calls).toEqual(['/api/v1/jobs/5/events', '/api/v1/jobs/5']);
  });
  it('polls when there is no event stream', async () => {
    let polls = 0;
    vi.stubGlobal('fetch', async (url: string) => {
      if (url.endsWith('/events')) return jsonResponse({ title: 'Not Found', status: 404, detail: 'no route' }, 404);
      polls++;
      return jsonResponse(job(polls < 3 ? { status: 'running', progress: polls / 3 } : { status: 'failed', error: { title: 'x', detail: 'y' } }));
    });
    const seen: Job[] = [];
    watchJob(job(), (j) => seen.push(j), 5);
    await until(() => seen.some((j) => j.status === 'failed'));
    expect(seen.map((j) => j.status)).toEqual(['running', 'running', 'failed']);
  });
  it('stops when asked', async () => {
    let polls = 0;
    vi.stubGlobal('fetch', async (url: string) => {
      if (url.endsWith('/events')) return jsonResponse({}, 404);
      polls++;
      return jsonResponse(job({ status: 'running' }));
    });
    const stop = watchJob(job(), () => {}, 5);
    await until(() => polls >= 1);
    stop();
    const n = polls;
    await new Promise((r) => setTimeout(r, 40));
    expect(polls).toBeLessThanOrEqual(n + 1);
  });
});
