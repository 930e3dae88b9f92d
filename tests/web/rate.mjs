// The web rater in a real browser (headless Chromium via playwright-core):
// sign in, wait until the clip's video plays, press key "3", wait until the
// rating has been sent. raters/tests/web.rs runs this and then checks the
// store; run by hand:
//
//   node tests/web/rate.mjs http://127.0.0.1:8765/
//
// Environment: MLRL_URL (or the first argument), MLRL_NAME (default "Ada"),
// MLRL_SCREENSHOT (save the page, video playing, as PNG there),
// MLRL_RESTART=1 (after the key press, wait until the page reports the
// server unreachable with the rating kept, print OFFLINE, and wait for it to
// be sent once the server is back), MLRL_SWITCH=OTHER (instead of rating:
// sign out, leave an unsent rating of cp-0 by NAME in the page's outbox, sign
// in as OTHER, print OTHER once it is clear OTHER sent nothing, sign out, sign
// in as NAME again with the personal code the page showed, and wait until
// the rating is sent), PLAYWRIGHT_CORE (the module's path;
// default .deps/node/node_modules/playwright-core), CHROMIUM (the browser;
// default /usr/bin/chromium).
//
// Prints PRESSED, OFFLINE (with MLRL_RESTART), OTHER (with MLRL_SWITCH) and
// SENT as it goes; exits 0
// on success, 1 with the reason on stderr otherwise.

import { pathToFileURL } from "node:url";

const url = process.env.MLRL_URL || process.argv[2];
if (!url) {
  console.error("usage: node tests/web/rate.mjs URL");
  process.exit(2);
}
const name = process.env.MLRL_NAME || "Ada";
const restart = process.env.MLRL_RESTART === "1";
const other = process.env.MLRL_SWITCH || "";
const pwPath = process.env.PLAYWRIGHT_CORE
  ? pathToFileURL(process.env.PLAYWRIGHT_CORE).href
  : new URL("../../.deps/node/node_modules/playwright-core/index.mjs", import.meta.url).href;
const { chromium } = await import(pwPath);

const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  headless: true,
  args: [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run",
  ],
});
let code = 0;
try {
  const page = await browser.newPage({ viewport: { width: 960, height: 1040 } });
  page.on("console", (m) => console.error("page:", m.type(), m.text()));
  page.on("pageerror", (e) => console.error("page error:", e.message));

  const signIn = async (who, code) => {
    await page.waitForSelector("#signin:not([hidden])", { timeout: 20000 });
    await page.fill("#name", who);
    await page.fill("#code", code || "");
    await page.click("#signin button[type=submit]");
    await page.waitForSelector("#rate:not([hidden]), #empty:not([hidden])", { timeout: 20000 });
  };
  await page.goto(url);
  await signIn(name);
  // A new name gets its personal code, shown once.
  await page.waitForSelector("#code-note:not([hidden])", { timeout: 5000 });
  const code = (await page.textContent("#code-value")).trim();
  if (!/^[a-z0-9]{4}-[a-z0-9]{4}-[a-z0-9]{4}$/.test(code)) throw new Error("no personal code: " + code);
  if (other) {
    await page.click("#signout");
    // What a page left behind when the server could not be reached: NAME's
    // rating of cp-0, and an item from before items named their rater.
    await page.waitForSelector("#signin:not([hidden])", { timeout: 20000 });
    await page.evaluate((who) => localStorage.setItem("mlrl-rater-outbox", JSON.stringify([
      { kind: "rate", segment: "cp-0", class: 2, rater: who },
      { kind: "rate", segment: "cp-1", class: 1 },
    ])), name);
    await page.reload();
    await signIn(other);
    await page.waitForTimeout(4000);
    const seen = await page.evaluate(() => [document.body.dataset.sent || "0", document.body.dataset.outbox]);
    if (seen[0] !== "0" || seen[1] !== "0") throw new Error(other + " sent or saw " + name + "'s outbox: " + seen);
    console.log("OTHER");
    await page.click("#signout");
    await signIn(name, code.toUpperCase().replace(/-/g, " "));
    await page.waitForFunction(() => Number(document.body.dataset.sent || 0) >= 1, null,
      { timeout: 20000, polling: 100 });
    console.log("SENT");
    await browser.close();
    process.exit(0);
  }
  await page.waitForSelector("#rate:not([hidden])", { timeout: 20000 });

  // The video plays: it has data for the current frame and its clock advances.
  await page.waitForFunction(() => {
    const v = document.getElementById("video");
    return v.readyState >= 2 && !v.paused && v.currentTime > 0;
  }, null, { timeout: 40000, polling: 100 });
  const t0 = await page.evaluate(() => document.getElementById("video").currentTime);
  await page.waitForFunction((t) => document.getElementById("video").currentTime !== t, t0,
    { timeout: 5000, polling: 50 });
  const shown = await page.evaluate(() => ({
    title: document.getElementById("task-title").textContent,
    buttons: Array.from(document.querySelectorAll(".class-button")).map((b) => b.textContent),
    width: document.getElementById("video").videoWidth,
  }));
  console.error("page shows:", JSON.stringify(shown));
  if (!shown.title || shown.buttons.length < 2 || !shown.width) throw new Error("the page is incomplete");
  if (process.env.MLRL_SCREENSHOT) {
    await page.screenshot({ path: process.env.MLRL_SCREENSHOT, fullPage: true });
  }

  await page.keyboard.press("3");
  await page.waitForSelector("#pending:not([hidden])", { timeout: 5000 });
  console.log("PRESSED");
  if (restart) {
    // The held rating was moved to the outbox, its send failed, the page says so.
    await page.waitForFunction(
      () => document.body.dataset.offline === "1" && Number(document.body.dataset.outbox) >= 1,
      null, { timeout: 30000, polling: 100 });
    console.log("OFFLINE");
  }
  await page.waitForFunction(() => Number(document.body.dataset.sent || 0) >= 1, null,
    { timeout: 40000, polling: 100 });
  console.log("SENT");
} catch (e) {
  console.error("rate.mjs:", e.message);
  code = 1;
} finally {
  await browser.close();
}
process.exit(code);
