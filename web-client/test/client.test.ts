import { afterEach, describe, expect, it, vi } from 'vitest';
import { api, ApiError, getToken, onUnauthorized, setToken } from '../src/api/client';

const problem = (status: number, detail: string) =>
  new Response(JSON.stringify({ type: 'urn:x', title: 'Unauthorized', status, detail }), { status, headers: { 'Content-Type': 'application/problem+json' } });

afterEach(() => {
  vi.unstubAllGlobals();
  setToken(null);
});

describe('api client', () => {
  it('asks for a token on 401, stores it and retries with Authorization: Bearer', async () => {
    const seen: (string | null)[] = [];
    vi.stubGlobal('fetch', async (_url: string, init: RequestInit) => {
      const auth = (init.headers as Record<string, string>).Authorization ?? null;
      seen.push(auth);
      return auth === 'Bearer s3cret' ? new Response('[]', { status: 200 }) : problem(401, 'token needed');
    });
    const ask = vi.fn(async () => 's3cret');
    onUnauthorized(ask);
    expect(await api.get('/trackers')).toEqual([]);
    expect(ask).toHaveBeenCalledOnce();
    expect(seen).toEqual([null, 'Bearer s3cret']);
    expect(getToken()).toBe('s3cret');
  });
  it('gives up with the problem when no token is given', async () => {
    vi.stubGlobal('fetch', async () => problem(401, 'token needed'));
    onUnauthorized(async () => null);
    await expect(api.get('/trackers')).rejects.toMatchObject({ status: 401 });
  });
  it('turns error answers into ApiError with the problem, and 404 into null for getOrNull', async () => {
    vi.stubGlobal('fetch', async () =>
      new Response(JSON.stringify({ type: 'urn:v', title: 'Unprocessable Entity', status: 422, detail: 'bad', errors: [{ field: 'name', message: 'no' }] }), {
        status: 422,
        headers: { 'Content-Type': 'application/problem+json' },
      }),
    );
    const e = (await api.post('/trackers', { name: '!' }).catch((x: unknown) => x)) as ApiError;
    expect(e).toBeInstanceOf(ApiError);
    expect(e.problem.errors).toEqual([{ field: 'name', message: 'no' }]);
    vi.stubGlobal('fetch', async () => problem(404, 'no route'));
    expect(await api.getOrNull('/trackers/x/model')).toBeNull();
  });
});

describe('asList', () => {
  it('accepts a bare array or an object holding one', async () => {
    const { asList } = await import('../src/api/client');
    expect(asList([1])).toEqual([1]);
    expect(asList({ jobs: [2], next: null })).toEqual([2]);
    expect(asList(null)).toEqual([]);
  });
});
