// Opens every example's report.html from file:// in headless Chromium (Debian's, driven
// over the DevTools protocol by puppeteer-core; no browser download) and checks the
// relightable view (issue 17): no console error, page error or failed request, no request
// that leaves file://, a WebGL canvas that draws a non-blank image, and a 3D and a far view
// that both change when the test hook moves the light. Usage: node check_view.js OUT_DIR
const fs = require('fs');
const path = require('path');
const puppeteer = require('puppeteer-core');

function pages(dir) {
  return fs.readdirSync(dir, { withFileTypes: true }).flatMap((e) =>
    e.isDirectory() ? pages(path.join(dir, e.name)) : e.name === 'report.html' ? [path.join(dir, e.name)] : []);
}

(async () => {
  const all = pages(process.argv[2]);
  if (all.length < Number(process.env.VIEW_MIN_PAGES || 6)) { console.error(`expected a report.html per example, found ${all.length}`); process.exit(1); }
  const browser = await puppeteer.launch({
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    headless: true,
    args: ['--no-sandbox', '--use-gl=angle', '--use-angle=swiftshader', '--enable-unsafe-swiftshader',
      '--disable-background-networking', '--disable-component-update', '--no-first-run'],
  });
  let bad = 0;
  for (const f of all) {
    const problems = [];
    const page = await browser.newPage();
    await page.setViewport({ width: 1280, height: 1000 });
    page.on('console', (m) => { if (m.type() === 'error' || m.type() === 'warn') problems.push(`console ${m.type()}: ${m.text()}`); });
    page.on('pageerror', (e) => problems.push(`page error: ${e.message}`));
    page.on('requestfailed', (r) => problems.push(`failed request: ${r.url()} ${r.failure() && r.failure().errorText}`));
    page.on('request', (r) => { if (!/^(file|data|blob):/.test(r.url())) problems.push(`request leaves the page: ${r.url()}`); });
    await page.goto('file://' + path.resolve(f), { waitUntil: 'load' });
    const hook = await page.evaluate(() => typeof window.glintView === 'object');
    if (!hook) problems.push('no window.glintView: the view did not start (WebGL missing?)');
    else {
      const a = await page.evaluate(() => { window.glintView.setLight(-0.5, 0.1); return window.glintView.stats(); });
      const b = await page.evaluate(() => { window.glintView.setLight(0.45, -0.35); return window.glintView.stats(); });
      const fmt = (x) => (x === null ? '-' : x.toFixed(3));
      console.log(`${f}: 3D covered ${fmt(a.covered)} mean ${fmt(a.mean)}, changed ${fmt(b.changed)} after the light move; far lit ${fmt(a.farLit)}/${fmt(b.farLit)}, changed ${fmt(b.farChanged)}`);
      if (!(a.covered > 0.05)) problems.push(`the WebGL canvas is blank (${fmt(a.covered)} of it differs from the background)`);
      if (!(b.changed > 0.01)) problems.push(`moving the light changed ${fmt(b.changed)} of the 3D view`);
      if (!(Math.max(a.farLit, b.farLit) > 0.001)) problems.push('the far view is black under both lights');
      if (!(b.farChanged > 0.001)) problems.push(`moving the light changed ${fmt(b.farChanged)} of the far view`);
    }
    if (process.env.VIEW_SHOT && f.includes(process.env.VIEW_SHOT)) {
      await page.screenshot({ path: `target/view-${process.env.VIEW_SHOT}.png`, fullPage: false });
    }
    await page.close();
    for (const p of problems) console.error(`FAILED ${f}: ${p}`);
    if (problems.length) bad++;
  }
  await browser.close();
  console.log(`${all.length - bad} of ${all.length} report pages pass the view check`);
  process.exit(bad ? 1 : 0);
})().catch((e) => { console.error(e); process.exit(1); });
