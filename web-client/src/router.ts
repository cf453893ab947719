// Hash routing: `#/page/arg?query`.
export interface Route {
  page: string;
  args: string[];
  query: URLSearchParams;
}

export function parseHash(hash: string): Route {
  const raw = hash.replace(/^#\/?/, '');
  const [path, q = ''] = raw.split('?', 2);
  const parts = path.split('/').filter(Boolean).map(decodeURIComponent);
  return { page: parts[0] ?? 'trackers', args: parts.slice(1), query: new URLSearchParams(q) };
}

export function href(page: string, args: (string | number)[] = [], query: Record<string, string | number | undefined> = {}): string {
  const q = new URLSearchParams();
  for (const [k, v] of Object.entries(query)) if (v !== undefined && v !== '') q.set(k, String(v));
  const path = [page, ...args.map((a) => encodeURIComponent(String(a)))].join('/');
  return `#/${path}${[...q].length ? '?' + q : ''}`;
}

export function go(page: string, args: (string | number)[] = [], query: Record<string, string | number | undefined> = {}): void {
  location.hash = href(page, args, query);
}

/** Draws the current page again (after a change the page should show). */
export function rerender(): void {
  window.dispatchEvent(new HashChangeEvent('hashchange'));
}
