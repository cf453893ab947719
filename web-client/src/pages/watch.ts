// Live job state: server-sent events from /jobs/{id}/events, falling back to
// polling GET /jobs/{id} when the stream is refused or ends early.
import type { Job } from '../api/types';
import { api, streamEvents } from '../api/client';
import { isFinal, jobUpdateFromEvent } from '../lib/sse';

export function watchJob(job: Job, onChange: (job: Job) => void, pollMs = 1000): () => void {
  let current = { ...job };
  let stopped = false;
  const ctrl = new AbortController();
  const emit = (patch: Partial<Job>) => {
    current = { ...current, ...patch };
    onChange(current);
  };
  const poll = async () => {
    while (!stopped && !isFinal(current.status)) {
      await new Promise((r) => setTimeout(r, pollMs));
      if (stopped) return;
      try {
        emit(await api.get<Job>(`/jobs/${job.id}`));
      } catch {
        /* keep trying */
      }
    }
  };
  (async () => {
    if (isFinal(current.status)) return;
    try {
      await streamEvents(
        `/jobs/${job.id}/events`,
        (e) => {
          const u = jobUpdateFromEvent(e);
          if (!u) return;
          const patch: Partial<Job> = { ...(u.job ?? {}) };
          if (u.progress != null) patch.progress = u.progress;
          if (u.stage != null) patch.stage = u.stage;
          if (u.status) patch.status = u.status;
          if (u.error !== undefined) patch.error = u.error;
          emit(patch);
          if (isFinal(patch.status)) ctrl.abort(); // done, whether or not the server closes the stream
        },
        ctrl.signal,
      );
    } catch {
      /* no stream: poll */
    }
    if (stopped) return;
    if (isFinal(current.status)) {
      // The final event may carry only the status: fetch the whole job once.
      try {
        emit(await api.get<Job>(`/jobs/${job.id}`));
      } catch {
        /* keep what we have */
      }
      return;
    }
    await poll();
  })();
  return () => {
    stopped = true;
    ctrl.abort();
  };
}
