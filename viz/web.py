"""Browser side shared by the HTML replay and the live view: an SVG fleet renderer.

Everything is inline (no external URLs): :func:`page` wraps the CSS, the renderer
(:data:`FLEET_JS`) and a page script into one HTML document. The renderer draws the
environment once (an endpoint is a ``<circle class="ep" data-endpoint=NAME>``) and then, on
each ``update(robots, hud)``, one ``<g class="robot" data-robot=ID data-x=X data-y=Y>``
per robot (disc of its radius with its id), its path ahead, goal and state rings; y is
flipped (SVG y grows downwards). ``toWorld`` and ``nearestEndpoint`` turn a click into an
endpoint (the console's goals).
"""

from __future__ import annotations

import html
import json
from typing import Any

from planner.environment import Environment


def env_geometry(env: Environment) -> dict[str, Any]:
    """The environment as compact JSON for the renderer (metres, 3 decimals)."""
    rm = env.roadmap

    def r3(v: float) -> float:
        return round(float(v), 3)

    bx = [p[0] for p in env.boundary]
    by = [p[1] for p in env.boundary]
    return {
        "name": env.name,
        "bounds": [r3(min(bx) - 1), r3(min(by) - 1), r3(max(bx) + 1), r3(max(by) + 1)],
        "boundary": [[r3(x), r3(y)] for x, y in env.boundary],
        "obstacles": [[[r3(x), r3(y)] for x, y in ob] for ob in env.obstacles],
        "edges": [r3(v) for v in rm.pos[rm.edges].ravel()] if rm.n_edges else [],
        "endpoints": {n: [r3(v) for v in rm.pos[i]] for n, i in env.endpoints.items()},
    }


CSS = """
body { margin: 0; font: 13px system-ui, sans-serif; background: #fafafa; color: #222; }
#wrap { position: relative; }
svg#fleet { display: block; width: 100%; height: calc(100vh - 44px); background: #fff; }
#hud { position: absolute; top: 8px; left: 8px; background: rgba(255,255,255,.88);
       border: 1px solid #999; border-radius: 4px; padding: 4px 8px;
       font: 12px ui-monospace, monospace; white-space: pre; }
#alerts { position: absolute; bottom: 8px; left: 8px; color: #e41a1c;
          font: 12px ui-monospace, monospace; white-space: pre; }
#bar { height: 44px; display: flex; align-items: center; gap: 10px; padding: 0 10px; }
#bar input[type=range] { flex: 1; }
.legend span { display: inline-block; width: 10px; height: 10px; border-radius: 50%;
               border: 2px solid; margin: 0 3px 0 10px; vertical-align: middle; }
"""

FLEET_JS = r"""
"use strict";
const SVGNS = "http://www.w3.org/2000/svg";
const COL = {wait: "#ff9900", hold: "#ffd700", alert: "#e41a1c", yield: "#984ea3",
             stop: "#666666"};
function el(tag, attrs, parent) {
  const e = document.createElementNS(SVGNS, tag);
  for (const k in attrs) e.setAttribute(k, attrs[k]);
  if (parent) parent.appendChild(e);
  return e;
}
function pts(list) { return list.map(p => p[0] + "," + (-p[1])).join(" "); }
function lum(hex) {
  const v = parseInt(hex.slice(1), 16);
  return 0.299 * (v >> 16) + 0.587 * ((v >> 8) & 255) + 0.114 * (v & 255);
}
class FleetView {
  constructor(svg, env) {
    this.svg = svg;
    this.robots = new Map();
    this.bounds = null;
    this.envLayer = el("g", {"class": "env"}, svg);
    this.pathLayer = el("g", {"class": "paths"}, svg);
    this.robotLayer = el("g", {"class": "robots"}, svg);
    if (env) this.drawEnv(env);
  }
  setBounds(b) {
    this.bounds = b;
    this.svg.setAttribute("viewBox", `${b[0]} ${-b[3]} ${b[2] - b[0]} ${b[3] - b[1]}`);
  }
  drawEnv(env) {
    this.setBounds(env.bounds);
    const g = this.envLayer;
    el("polygon", {points: pts(env.boundary), fill: "#f7f7f2", stroke: "#333",
                   "stroke-width": 0.12}, g);
    for (const ob of env.obstacles)
      el("polygon", {points: pts(ob), fill: "#8c8c8c", stroke: "#555", "stroke-width": 0.06}, g);
    const e = env.edges, d = [];
    for (let i = 0; i < e.length; i += 4)
      d.push(`M${e[i]} ${-e[i + 1]}L${e[i + 2]} ${-e[i + 3]}`);
    el("path", {d: d.join(""), stroke: "#9ecae1", "stroke-width": 0.04, fill: "none"}, g);
    this.endpoints = env.endpoints;
    for (const name in env.endpoints) {
      const p = env.endpoints[name];
      const c = el("circle", {cx: p[0], cy: -p[1], r: 0.18, fill: "#d94801",
                              "class": "ep", "data-endpoint": name}, g);
      el("title", {}, c).textContent = name;
    }
  }
  toWorld(clientX, clientY) {  // a page pixel -> metres
    const m = this.svg.getScreenCTM();
    if (!m) return null;
    const p = new DOMPoint(clientX, clientY).matrixTransform(m.inverse());
    return [p.x, -p.y];
  }
  nearestEndpoint(xy, within) {  // the endpoint nearest xy (m), if within that distance
    let best = null, bd = within;
    for (const name in (this.endpoints || {})) {
      const p = this.endpoints[name], d = Math.hypot(p[0] - xy[0], p[1] - xy[1]);
      if (d <= bd) { best = name; bd = d; }
    }
    return best;
  }
  fit(robots) {  // no environment: grow the view to contain every robot seen
    let b = this.bounds ? this.bounds.slice() : null;
    for (const r of robots) {
      const q = [r.x - 2, r.y - 2, r.x + 2, r.y + 2];
      b = b ? [Math.min(b[0], q[0]), Math.min(b[1], q[1]),
               Math.max(b[2], q[2]), Math.max(b[3], q[3])] : q;
    }
    if (b && (!this.bounds || b.some((v, i) => v !== this.bounds[i]))) this.setBounds(b);
  }
  marker(r) {
    let m = this.robots.get(r.id);
    if (m) return m;
    const g = el("g", {"class": "robot", "data-robot": r.id}, this.robotLayer);
    m = {g: g,
         disc: el("circle", {r: r.r, fill: r.color, stroke: "#000", "stroke-width": 0.06}, g),
         label: el("text", {"text-anchor": "middle", "dominant-baseline": "central",
                            "font-size": r.r * 0.9, fill: lum(r.color) > 150 ? "#000" : "#fff"},
                   g),
         path: el("polyline", {fill: "none", stroke: r.color, "stroke-width": 0.1,
                               "stroke-opacity": 0.8}, this.pathLayer),
         goal: el("path", {stroke: r.color, "stroke-width": 0.16, fill: "none"},
                  this.pathLayer),
         wgoal: el("rect", {width: 0.6, height: 0.6, fill: "none", stroke: COL.wait,
                            "stroke-width": 0.1}, this.pathLayer)};
    m.label.textContent = r.id;
    this.robots.set(r.id, m);
    return m;
  }
  update(robots) {
    const seen = new Set();
    for (const r of robots) {
      const m = this.marker(r);
      seen.add(r.id);
      m.g.style.display = "";
      m.g.setAttribute("transform", `translate(${r.x},${-r.y})`);
      m.g.setAttribute("data-x", r.x.toFixed(3));
      m.g.setAttribute("data-y", r.y.toFixed(3));
      m.g.setAttribute("data-state", r.alert ? "alert" : r.holder ? "holder" :
                       r.late === "yield" ? "yielding" : r.late === "stop" ? "stopped" :
                       r.waiting ? "waiting" : "");
      m.disc.setAttribute("r", r.r);
      m.disc.setAttribute("fill", r.alert ? COL.alert : r.color);
      const ring = r.holder ? COL.hold : r.late ? COL[r.late] : r.waiting ? COL.wait : null;
      m.disc.setAttribute("stroke", ring || "#000");
      m.disc.setAttribute("stroke-width", ring ? 0.22 : 0.06);
      m.disc.setAttribute("stroke-dasharray", r.late === "yield" ? "0.25 0.15" : "");
      m.path.setAttribute("points", r.path && r.path.length > 1 ? pts(r.path) : "");
      if (r.goal) {
        const [x, y] = [r.goal[0], -r.goal[1]], s = 0.35;
        m.goal.setAttribute("d", `M${x - s} ${y - s}L${x + s} ${y + s}M${x - s} ${y + s}` +
                                 `L${x + s} ${y - s}`);
      } else m.goal.setAttribute("d", "");
      if (r.waitGoal) {
        m.wgoal.setAttribute("x", r.waitGoal[0] - 0.3);
        m.wgoal.setAttribute("y", -r.waitGoal[1] - 0.3);
        m.wgoal.style.display = "";
      } else m.wgoal.style.display = "none";
    }
    for (const [id, m] of this.robots) {
      if (!seen.has(id)) {
        m.g.style.display = "none";
        m.path.setAttribute("points", "");
        m.goal.setAttribute("d", "");
        m.wgoal.style.display = "none";
      }
    }
  }
}
function hud(t, done, total, queue, decimals) {
  return `t = ${t.toFixed(decimals)} s\ntasks done ${done}/${total}\ntoken queue ${queue}`;
}
"""


LEGEND = (
    '<span class="legend"><span style="border-color:#ff9900"></span>waiting for the token'
    '<span style="border-color:#ffd700"></span>holds the token'
    '<span style="border-color:#984ea3;border-style:dashed"></span>lets a robot pass first'
    '<span style="border-color:#666666"></span>stopped (late)'
    '<span style="border-color:#e41a1c;background:#e41a1c"></span>alert</span>'
)


def page(
    title: str, body: str, script: str, data: dict[str, Any] | None = None, css: str = ""
) -> str:
    """One self-contained HTML document: CSS (and ``css``), renderer, optional JSON data,
    page script."""
    blob = ""
    if data is not None:
        text = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
        blob = f'<script type="application/json" id="data">{text}</script>\n'
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">\n'
        f"<title>{html.escape(title)}</title>\n"
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        '<link rel="icon" href="data:,">\n'
        f"<style>{CSS}{css}</style></head>\n<body>\n{body}\n{blob}"
        f"<script>{FLEET_JS}\n{script}</script>\n</body></html>\n"
    )
