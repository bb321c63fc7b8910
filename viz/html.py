"""Self-contained HTML replay: an SVG animation driven by the embedded trajectory data.

The file embeds the environment geometry and the :meth:`Timeline.to_json` data and plays
them in the browser (play/pause, time slider, speed); it needs no network. It follows the
same rules as the GIF (see :mod:`viz.timeline`) and plays continuously at ``speed`` ×
real time (``fps`` does not apply). ``document.body.dataset.t`` holds the shown time;
``file.html#t=30`` (or ``?t=30``) opens it paused at fleet time 30 s.
"""

from __future__ import annotations

from pathlib import Path

from planner.environment import Environment
from viz.timeline import Timeline
from viz.web import LEGEND, env_geometry, page

BODY = """<div id="wrap"><svg id="fleet" xmlns="http://www.w3.org/2000/svg"></svg>
<div id="hud"></div><div id="alerts"></div></div>
<div id="bar"><button id="play">pause</button>
<input id="slider" type="range" step="any">
<select id="speed"></select><span id="title"></span>LEGEND</div>""".replace("LEGEND", LEGEND)

PLAYER_JS = r"""
const D = JSON.parse(document.getElementById("data").textContent);
const T = D.timeline;
const view = new FleetView(document.getElementById("fleet"), D.env);
const tracks = Object.entries(T.tracks).map(
  ([id, tr]) => Object.assign({id: id, times: tr.commits.map(c => c[0])}, tr));
const queueTimes = T.queue.map(q => q[0]);
function bisect(a, t) {
  let lo = 0, hi = a.length;
  while (lo < hi) { const m = (lo + hi) >> 1; if (a[m] <= t) lo = m + 1; else hi = m; }
  return lo;
}
function at(k, t) {  // position on flat knots [t, x, y, ...] at time t
  const n = k.length / 3;
  if (t <= k[0]) return [k[1], k[2]];
  if (t >= k[3 * (n - 1)]) return [k[3 * n - 2], k[3 * n - 1]];
  let lo = 0, hi = n - 1;
  while (hi - lo > 1) { const m = (lo + hi) >> 1; if (k[3 * m] <= t) lo = m; else hi = m; }
  const f = (t - k[3 * lo]) / (k[3 * hi] - k[3 * lo]);
  return [k[3 * lo + 1] + f * (k[3 * hi + 1] - k[3 * lo + 1]),
          k[3 * lo + 2] + f * (k[3 * hi + 2] - k[3 * lo + 2])];
}
function inside(ivs, t) {
  for (const v of ivs) if (v[0] <= t && t < v[1]) return v;
  return null;
}
function stateAt(t) {
  const flashing = T.flashes.filter(f => f[0] <= t && t < f[1]);
  const red = new Set(flashing.flatMap(f => f[2]));
  const robots = [];
  for (const tr of tracks) {
    const i = bisect(tr.times, t) - 1;
    if (i < 0) continue;
    const k = tr.commits[i][1], arrival = tr.commits[i][2];
    const [x, y] = at(k, t);
    const ahead = t < arrival;
    let path = null;
    if (ahead) {
      path = [[x, y]];
      for (let j = 0; j < k.length; j += 3) if (k[j] > t) path.push([k[j + 1], k[j + 2]]);
    }
    const w = inside(tr.waits, t);
    robots.push({id: tr.id, x: x, y: y, r: tr.radius, color: tr.color, path: path,
                 goal: ahead ? [k[k.length - 2], k[k.length - 1]] : null,
                 waiting: !!w, waitGoal: w && w[2] ? (D.env.endpoints[w[2]] || null) : null,
                 holder: !!inside(tr.holds, t), alert: red.has(tr.id)});
  }
  const qi = bisect(queueTimes, t) - 1;
  return {robots: robots, done: bisect(T.done, t), queue: qi >= 0 ? T.queue[qi][1] : 0,
          alerts: flashing.map(f => f[3])};
}
const slider = document.getElementById("slider"), play = document.getElementById("play");
const speedSel = document.getElementById("speed");
slider.min = D.from; slider.max = D.to;
for (const s of [0.5, 1, 2, 4, 8, 16, 32]) {
  const o = document.createElement("option");
  o.value = s; o.textContent = s + "x"; speedSel.appendChild(o);
}
speedSel.value = String(D.speed);
document.getElementById("title").textContent = D.title;
let t = D.from, playing = true, last = null;
const fixed = /[#&?]t=([-0-9.eE+]+)/.exec(location.hash + location.search);  // #t=30: paused
if (fixed) { t = Math.min(D.to, Math.max(D.from, Number(fixed[1]))); playing = false; }
play.textContent = playing ? "pause" : "play";
function show() {
  const s = stateAt(t);
  view.update(s.robots);
  document.getElementById("hud").textContent = hud(t, s.done, T.total, s.queue, 1);
  document.getElementById("alerts").textContent = s.alerts.slice(-3).join("\n");
  slider.value = t;
  document.body.dataset.t = t.toFixed(3);
}
function tick(now) {
  if (playing && last !== null) {
    t += (now - last) / 1000 * Number(speedSel.value);
    if (t >= D.to) t = D.from;  // loop
  }
  last = now;
  show();
  requestAnimationFrame(tick);
}
play.onclick = () => { playing = !playing; play.textContent = playing ? "pause" : "play"; };
slider.oninput = () => { t = Number(slider.value); show(); };
document.addEventListener("keydown", e => {
  if (e.key === " ") { play.onclick(); e.preventDefault(); }
});
show();
document.body.dataset.ready = "1";
requestAnimationFrame(tick);
"""


def write_html(
    env: Environment,
    timeline: Timeline,
    out: Path,
    t_from: float,
    t_to: float,
    speed: float,
) -> Path:
    """Write the self-contained HTML replay of ``[t_from, t_to]`` to ``out``."""
    data = {
        "env": env_geometry(env),
        "timeline": timeline.to_json(),
        "from": t_from,
        "to": t_to,
        "speed": speed,
        "title": f"{timeline.rec.env_name}: {len(timeline.tracks)} robots",
    }
    out.write_text(page(f"COBRA replay: {timeline.rec.env_name}", BODY, PLAYER_JS, data))
    return out
