import './styles.css';
import { getToken, onUnauthorized, setToken } from './api/client';
import { parseHash, type Route } from './router';
import { h, clear, errorBox } from './ui/dom';
import { renderTrackers } from './pages/trackers';
import { renderTools } from './pages/tools';
import { renderSessions } from './pages/sessions';
import { renderJobs } from './pages/jobs';
import { renderResults } from './pages/results';

export type Cleanup = () => void;
type Page = (root: HTMLElement, route: Route) => Promise<Cleanup | void>;

const PAGES: Record<string, { title: string; render: Page }> = {
  trackers: { title: 'Trackers', render: renderTrackers },
  tools: { title: 'Tools', render: renderTools },
  sessions: { title: 'Sessions', render: renderSessions },
  jobs: { title: 'Jobs', render: renderJobs },
  results: { title: 'Results', render: renderResults },
};

const nav = h(
  'nav',
  {},
  Object.entries(PAGES).map(([key, p]) => h('a', { href: `#/${key}`, 'data-page': key, 'data-testid': `nav-${key}` }, p.title)),
);
const tokenButton = h('button', { class: 'link', type: 'button', onclick: () => void askForToken('Set the API token.') }, '');
const main = h('main', { id: 'page' });
document.body.append(
  h('header', {}, h('a', { class: 'brand', href: '#/trackers' }, 'trackerr'), nav, h('span', { class: 'spacer' }), tokenButton),
  main,
);

function updateTokenButton(): void {
  tokenButton.textContent = getToken() ? 'token ✓' : 'set token';
}

// ---- the token dialog (on 401) ----
let pending: Promise<string | null> | null = null;
function askForToken(reason: string): Promise<string | null> {
  pending ??= new Promise<string | null>((resolve) => {
    const input = h('input', { type: 'password', name: 'token', autocomplete: 'off', placeholder: 'trk_…', 'data-testid': 'token-input' });
    const dialog = h(
      'dialog',
      { class: 'token-dialog' },
      h(
        'form',
        { method: 'dialog' },
        h('h3', {}, 'API token'),
        h('p', {}, reason || 'The server asks for a token.'),
        h('p', { class: 'hint' }, 'Create one with `trackerr token create --scope lab --name NAME`. It is kept in this browser (localStorage).'),
        input,
        h(
          'div',
          { class: 'row' },
          h('button', { value: 'ok', 'data-testid': 'token-save' }, 'Use token'),
          h('button', { value: 'clear', type: 'submit' }, 'Forget token'),
          h('button', { value: 'cancel', formnovalidate: true }, 'Cancel'),
        ),
      ),
    );
    dialog.addEventListener('close', () => {
      const v = input.value.trim();
      if (dialog.returnValue === 'clear') setToken(null);
      const token = dialog.returnValue === 'ok' && v ? v : null;
      if (token) setToken(token);
      dialog.remove();
      pending = null;
      updateTokenButton();
      resolve(token);
    });
    document.body.append(dialog);
    dialog.showModal();
  });
  return pending;
}
onUnauthorized(askForToken);

// ---- routing ----
let cleanup: Cleanup | void;
let generation = 0;
async function route(): Promise<void> {
  const r = parseHash(location.hash);
  const page = PAGES[r.page] ?? PAGES.trackers;
  nav.querySelectorAll('a').forEach((a) => a.classList.toggle('active', a.dataset.page === (PAGES[r.page] ? r.page : 'trackers')));
  document.title = `${page.title} — trackerr`;
  if (cleanup) cleanup();
  cleanup = undefined;
  const mine = ++generation;
  const root = h('div', { class: 'page', 'data-testid': `page-${r.page}` });
  clear(main, root);
  try {
    const c = await page.render(root, r);
    if (mine === generation) cleanup = c;
    else if (c) c();
  } catch (e) {
    root.append(errorBox(e));
  }
}
window.addEventListener('hashchange', () => void route());
updateTokenButton();
void route();
