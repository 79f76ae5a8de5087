// Bundles the hub's web pages: node build.mjs SOURCE_DIR NODE_MODULES OUTPUT_DIR.
// Pages and styles are copied, the page scripts bundled (three.js inside), the selector
// worker and OpenCV.js copied as they are (the worker loads OpenCV.js with importScripts).
import * as esbuild from 'esbuild';
import { copyFileSync, mkdirSync } from 'node:fs';
import { join } from 'node:path';

const [source, nodeModules, output] = process.argv.slice(2);
if (!source || !nodeModules || !output) {
  console.error('usage: node build.mjs SOURCE_DIR NODE_MODULES OUTPUT_DIR');
  process.exit(2);
}
mkdirSync(join(output, 'assets'), { recursive: true });
await esbuild.build({
  entryPoints: { capture: join(source, 'src/capture.js'), viewer: join(source, 'src/viewer.js') },
  bundle: true,
  minify: true,
  format: 'esm',
  target: ['chrome100', 'safari15'],
  outdir: join(output, 'assets'),
  nodePaths: [nodeModules],
  logLevel: 'warning',
});
for (const page of ['capture.html', 'viewer.html']) copyFileSync(join(source, page), join(output, page));
copyFileSync(join(source, 'style.css'), join(output, 'assets/style.css'));
copyFileSync(join(source, 'src/selector-worker.js'), join(output, 'assets/selector-worker.js'));
copyFileSync(join(nodeModules, '@techstark/opencv-js/dist/opencv.js'), join(output, 'assets/opencv.js'));
