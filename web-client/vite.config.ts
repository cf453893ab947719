import { defineConfig } from 'vitest/config';

// The server serves dist/ at `/` and the API at `/api/v1` (same origin).
// `npm run dev` proxies the API to a local server (TRACKERR_URL, default :8080).
export default defineConfig({
  base: '/',
  build: {
    outDir: 'dist',
    target: 'es2022',
    chunkSizeWarningLimit: 5000, // plotly is one lazily loaded ~4.6 MB chunk
    rolldownOptions: { checks: { pluginTimings: false } },
  },
  server: {
    proxy: {
      // The server refuses writes whose Origin is not its own (docs/reliability.md,
      // "Host and Origin"): the dev page's Origin is rewritten to the server's.
      '/api': {
        target: process.env.TRACKERR_URL ?? 'http://127.0.0.1:8080',
        changeOrigin: true,
        configure: (proxy, options) => {
          proxy.on('proxyReq', (req) => {
            if (req.getHeader('origin')) req.setHeader('origin', new URL(String(options.target)).origin);
          });
        },
      },
    },
  },
  test: {
    include: ['test/**/*.test.ts'],
    environment: 'node',
  },
});
