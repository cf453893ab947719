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
      '/api': { target: process.env.TRACKERR_URL ?? 'http://127.0.0.1:8080', changeOrigin: true },
    },
  },
  test: {
    include: ['test/**/*.test.ts'],
    environment: 'node',
  },
});
