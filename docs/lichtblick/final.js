// usage: node final.js OUT.png [index-b.html] [seekFraction]
const { chromium } = require('/tmp/fx/lb/node_modules/playwright-core');
(async () => {
  const [out, pg = '', frac = '0.6'] = process.argv.slice(2);
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', headless: true,
    args: ['--no-sandbox', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist'] });
  const page = await browser.newPage({ viewport: { width: 1600, height: 1000 } });
  page.on('pageerror', e => console.log('[pageerror]', e.message.slice(0, 300)));
  await page.goto('http://127.0.0.1:8765/' + pg + '?ds=remote-file&ds.url=' + encodeURIComponent('http://127.0.0.1:8765/out.mcap'));
  await page.waitForTimeout(15000);
  // close the left sidebar (the X next to the Panel/Topics/Alerts/Layouts tabs)
  const close = page.locator('[role="tablist"]').first().locator('xpath=ancestor::*[.//*[@data-testid="CloseIcon"]][1]').locator('[data-testid="CloseIcon"]').first();
  if (await close.count()) { await close.click(); } else { console.log('no sidebar close button'); }
  const slider = page.locator('[data-testid="playback-slider"]');
  const bb = await slider.boundingBox();
  await page.mouse.click(bb.x + bb.width * +frac, bb.y + bb.height / 2);
  await page.waitForTimeout(8000);
  await page.mouse.move(5, 500);
  await page.waitForTimeout(1000);
  await page.screenshot({ path: out });
  console.log('time:', await page.locator('[data-testid="playback-time-display-toggle-button"]').innerText().catch(() => '?'));
  await browser.close();
})().catch(e => { console.error(e); process.exit(1); });
