"""The operator console's page: the live map with a side panel that acts.

The panel (polls ``board.json`` twice a second) has the identity line (``--secure``: an
operator name to act as, read-only until then), fleet stop/resume, the last answers, the
robot table (state, task, position, last heard, delayed/stopped, paused, pause/resume),
the task form (a robot or "any idle", also picked by clicking it on the map or its name
in the table; goals typed or clicked on the map, several in order), the task queue
(cancel) and history with times, and the roster (add/remove). Every button posts
``{"op", ...}`` to ``api/action`` and shows the answer's one line. Tables are updated
cell by cell (rows keyed by id), so a button under the mouse stays where it is between
polls.
"""

from __future__ import annotations

import json

from viz.console import Console, load
from viz.live import BODY as MAP_BODY
from viz.live import LIVE_JS, LiveView
from viz.web import page

SIDE = """<div id="side">
<section id="who"><b>Operator</b> <span id="identity">...</span>
 <span id="login" hidden><input id="as" placeholder="operator name" size="12">
 <button id="login-btn">act as</button></span>
 <span class="right">fleet <b id="fleet-state">?</b>
 <button id="fleet-stop" class="act danger">stop fleet</button>
 <button id="fleet-resume" class="act">resume fleet</button></span></section>
<div id="msg" class="msg"></div>
<section><h3>Robots</h3><table id="robots"><thead><tr><th>robot</th><th>state</th>
<th>task</th><th>position</th><th title="since its status last answered">heard</th>
<th>late</th><th>paused</th><th></th></tr>
</thead><tbody></tbody></table></section>
<section id="new-task"><h3>New task</h3>
<label>robot <select id="task-robot"><option value="any">any idle</option></select></label>
<button id="task-any" title="the idle robot nearest the first goal">any idle</button>
<label>goals <input id="task-goals" size="22" placeholder="E5 E17 (or click the map)"></label>
<label>if busy <select id="task-busy"><option>wait</option><option>reject</option></select>
</label>
<button id="task-submit" class="act">submit</button>
<button id="task-clear">clear</button></section>
<section><h3>Queue</h3><table id="queue"><thead><tr><th>task</th><th>robot</th>
<th>goal</th><th>state</th><th>since</th><th>times (fleet s)</th><th></th></tr></thead>
<tbody></tbody></table></section>
<section><h3>History</h3><table id="history"><thead><tr><th>task</th><th>robot</th>
<th>goal</th><th>result</th><th>accepted</th><th>ended</th><th>reason</th></tr></thead>
<tbody></tbody></table></section>
<section id="roster-box"><h3>Roster</h3><div id="roster"></div>
<label>robot <input id="roster-robot" size="6" placeholder="r9"></label>
<label>at <input id="roster-at" size="6" placeholder="E5"></label>
<button id="roster-add" class="act">add</button>
<button id="roster-remove" class="act danger">remove</button></section>
<section><h3>Answers</h3><ol id="log"></ol></section>
</div>"""

BODY = f'<div id="main"><div id="left">{MAP_BODY}</div>{SIDE}</div>'

CSS = """
#main { display: flex; height: 100vh; }
#left { flex: 1; min-width: 300px; }
#side { width: 680px; overflow-y: auto; border-left: 1px solid #ccc; padding: 6px 10px;
        background: #fff; }
#side h3 { margin: 10px 0 4px; font-size: 13px; }
#side table { border-collapse: collapse; width: 100%; font: 12px ui-monospace, monospace; }
#side th, #side td { border-bottom: 1px solid #eee; padding: 2px 4px; text-align: left;
                     white-space: nowrap; }
#side section { overflow-x: auto; }
#side label { margin-right: 8px; }
#side .right { float: right; }
.msg { min-height: 18px; margin: 6px 0; padding: 3px 6px; border-radius: 3px; }
.msg.ok { background: #e5f5e0; } .msg.err { background: #fde0dd; }
#log { font: 11px ui-monospace, monospace; margin: 0; padding-left: 20px; color: #444; }
#log .err { color: #b30000; }
button.danger { color: #b30000; }
tr.stale td { color: #999; }
td.late-stop { color: #666; font-weight: bold; } td.late-yield { color: #984ea3; }
td.paused { color: #d94801; font-weight: bold; }
"""

CONSOLE_JS = r"""
let me = sessionStorage.getItem("cobra-operator") || null, mode = null, board = null;
const $ = id => document.getElementById(id);
function esc(s) { return s === null || s === undefined ? "" : String(s); }
function fmt(t) { return t === null || t === undefined ? "" : Number(t).toFixed(1); }
function say(ok, text) {
  const m = $("msg");
  m.textContent = text; m.className = "msg " + (ok ? "ok" : "err");
  document.body.dataset.answers = String(Number(document.body.dataset.answers || 0) + 1);
}
async function act(req) {
  if (mode && mode.secure && me) req.as = me;
  try {
    const r = await fetch("api/action", {method: "POST", cache: "no-store",
      headers: {"Content-Type": "application/json"}, body: JSON.stringify(req)});
    const a = await r.json();
    say(a.ok, a.text);
    return a;
  } catch (e) { say(false, req.op + ": the view does not answer"); return {ok: false}; }
}
function canAct() { return !!mode && (!mode.secure || !!me); }
function sync(tbody, rows, cells, buttons) {  // rows keyed by row.key; cells: row -> [text]
  const keep = new Set(rows.map(r => r.key));
  for (const tr of Array.from(tbody.children)) if (!keep.has(tr.dataset.key)) tr.remove();
  let prev = null;
  for (const row of rows) {
    let tr = tbody.querySelector(`tr[data-key="${CSS.escape(row.key)}"]`);
    const vals = cells(row);
    if (!tr) {
      tr = document.createElement("tr"); tr.dataset.key = row.key;
      for (let i = 0; i < vals.length; i++) tr.appendChild(document.createElement("td"));
      if (buttons) { const td = document.createElement("td"); tr.appendChild(td);
                     for (const b of buttons) {
                       const e = document.createElement("button");
                       e.className = "act " + b.cls; e.onclick = () => b.click(tr.dataset.key, e);
                       td.appendChild(e); } }
    }
    vals.forEach((v, i) => {
      const td = tr.children[i], text = esc(Array.isArray(v) ? v[0] : v);
      if (td.textContent !== text) td.textContent = text;
      const cls = Array.isArray(v) ? v[1] : "";
      if (td.className !== cls) td.className = cls;
    });
    if (buttons) buttons.forEach((b, i) => {
      const e = tr.lastChild.children[i], label = b.label(row);
      if (e.textContent !== label) e.textContent = label;
      e.dataset.label = label; e.hidden = label === "";
      e.disabled = !canAct();
    });
    tr.className = row.cls || "";
    if ((prev ? prev.nextSibling : tbody.firstChild) !== tr)
      tbody.insertBefore(tr, prev ? prev.nextSibling : tbody.firstChild);
    prev = tr;
  }
}
function robotState(r) { return r.state + (r.member === false ? " (not a member)" : ""); }
function render(b) {
  board = b; mode = b.mode;
  if (!mode.secure) { $("identity").textContent = "acting as " + mode.operator +
                        " (no --secure: anyone on this machine can)"; $("login").hidden = true; }
  else if (me) { $("identity").textContent = "acting as " + me; $("login").hidden = true; }
  else { $("identity").textContent = "read-only viewer"; $("login").hidden = false; }
  document.body.dataset.canAct = canAct() ? "1" : "0";
  $("fleet-state").textContent = b.fleet || "?";
  sync($("robots").tBodies[0], b.robots.map(r => Object.assign({key: r.id,
        cls: r.stale ? "stale" : ""}, r)),
       r => [r.id, robotState(r), r.task ? r.task + (r.goal ? " → " + r.goal : "") : "",
             r.x === null || r.state === "idle" ? esc(r.at) : `(${fmt(r.x)}, ${fmt(r.y)})`,
             r.heard_s === null ? "never" : r.heard_s.toFixed(1) + " s",
             [r.late === "stop" ? "stopped" : r.late ? r.late.replace("yield", "yields") : "",
              r.late ? "late-" + r.late.split(" ")[0] : ""],
             [r.paused ? "by " + r.holds.join(", ") : "", r.paused ? "paused" : ""]],
       [{cls: "pause", label: r => r.paused ? "resume" : "pause",
         click: (id, e) => act({op: e.dataset.label === "resume" ? "resume" : "pause",
                                robot: id})}]);
  const sel = $("task-robot"), have = new Set(Array.from(sel.options).map(o => o.value));
  for (const r of b.robots) if (!have.has(r.id)) {
    const o = document.createElement("option"); o.value = r.id; o.textContent = r.id;
    sel.appendChild(o); }
  const times = t => Object.entries(t.times).sort((a, b) => a[1] - b[1])
                      .map(([k, v]) => k + " " + fmt(v)).join(", ");
  sync($("queue").tBodies[0], b.queue.map(t => Object.assign({key: t.task_id}, t)),
       t => [t.task_id, t.robot, t.goal, t.state, fmt(t.t), times(t)],
       [{cls: "cancel", label: t => t.state === "departed" ? "" : "cancel",
         click: id => act({op: "cancel", task_id: id,
                           robot: (board.queue.find(t => t.task_id === id) || {}).robot})}]);
  sync($("history").tBodies[0], b.history.map(t => Object.assign({key: t.task_id}, t)),
       t => [t.task_id, t.robot, t.goal, t.state, fmt(t.times.accepted), fmt(t.t),
             esc(t.reason)]);
  const ros = $("roster");
  const text = b.roster ? "members: " + b.roster.members.join(" ") + "; acceptors: " +
                          b.roster.acceptors.join(" ") : "no roster seen yet";
  if (ros.textContent !== text) ros.textContent = text;
  const log = $("log"), lines = b.log.map(l => (l.ok ? "ok: " : "no: ") + l.text);
  if (log.dataset.text !== lines.join("\n")) {
    log.dataset.text = lines.join("\n"); log.textContent = "";
    b.log.forEach((l, i) => { const li = document.createElement("li");
      li.textContent = lines[i]; li.className = l.ok ? "ok" : "err"; log.appendChild(li); });
  }
  for (const e of document.querySelectorAll("#side > section button.act"))
    if (!e.closest("table")) e.disabled = !canAct();
  document.body.dataset.board = String(Number(document.body.dataset.board || 0) + 1);
}
function pollBoard() {
  fetch("board.json", {cache: "no-store"}).then(r => r.json()).then(render)
    .catch(() => {}).finally(() => setTimeout(pollBoard, 500));
}
$("task-submit").onclick = () => act({op: "task", robot: $("task-robot").value,
  goals: $("task-goals").value, if_busy: $("task-busy").value});
$("task-clear").onclick = () => { $("task-goals").value = ""; };
$("task-any").onclick = () => { $("task-robot").value = "any";
                               say(true, "the nearest idle robot gets the next task"); };
$("fleet-stop").onclick = () => act({op: "stop"});
$("fleet-resume").onclick = () => act({op: "go"});
$("roster-add").onclick = () => act({op: "add", robot: $("roster-robot").value,
                                     at: $("roster-at").value});
$("roster-remove").onclick = () => act({op: "remove", robot: $("roster-robot").value,
                                        at: $("roster-at").value});
$("login-btn").onclick = async () => {
  const name = $("as").value.trim();
  const a = await act({op: "login", as: name});
  if (a.ok) { me = name; sessionStorage.setItem("cobra-operator", name); }
};
function pick(robot) {
  const sel = $("task-robot");
  if (!Array.from(sel.options).some(o => o.value === robot)) return;
  sel.value = robot;
  say(true, "robot " + robot + " picked for the next task");
}
$("robots").addEventListener("click", ev => {  // a robot from the table (its name)
  const td = ev.target.closest("td");
  if (td && td.cellIndex === 0) pick(td.parentElement.dataset.key);
});
$("fleet").addEventListener("click", ev => {  // a robot or a goal from the map
  const g = ev.target.closest && ev.target.closest("g.robot");
  if (g) { pick(g.dataset.robot); return; }
  const xy = view.toWorld(ev.clientX, ev.clientY);
  const name = xy && view.nearestEndpoint(xy, 1.0);
  if (!name) return;
  const f = $("task-goals");
  f.value = (f.value.trim() ? f.value.trim() + " " : "") + name;
  say(true, "goal " + name + " added (goals: " + f.value + ")");
});
pollBoard();
"""


def install(view: LiveView, console: Console) -> None:
    """Make ``view`` serve the console: its page, ``board.json``, ``api/action``, and the
    robots' events and poses fed to ``console``."""
    view.set_page(page("COBRA fleet, console", BODY, LIVE_JS + CONSOLE_JS, css=CSS))
    view.routes["/board.json"] = lambda: json.dumps(console.snapshot()).encode()

    def post(path: str, data: bytes) -> tuple[int, bytes]:
        if path != "/api/action":
            return 404, b'{"ok": false, "text": "no such action path"}'
        code, answer = console.handle(load(data))
        return code, json.dumps(answer).encode()

    view.post = post
    view.event_listeners.append(console.on_event)
    console.poses = view.moving
