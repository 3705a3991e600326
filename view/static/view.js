// hcswarm's live view: draws each snapshot from /events; model control through /api.
"use strict";

const PALETTE = ["#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4", "#f032e6", "#bfef45",
  "#fabed4", "#469990", "#dcbeff", "#9a6324", "#800000", "#aaffc3", "#808000", "#000075"];
const canvas = document.getElementById("arena");
const ctx = canvas.getContext("2d");
const $ = (id) => document.getElementById(id);
// The last snapshot and how many arrived: read by the browser test.
window.hcswarm = { state: null, frames: 0, modelsLoaded: 0 };

function classColour(c) { return PALETTE[c % PALETTE.length]; }

function esc(s) {
  return String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
}

function fit() {
  const side = Math.max(320, Math.min(window.innerHeight, window.innerWidth - 400));
  if (canvas.width !== side) { canvas.width = side; canvas.height = side; }
}

function draw(s) {
  fit();
  const w = canvas.width, h = canvas.height;
  ctx.clearRect(0, 0, w, h);
  let half = s.scene ? s.scene.half_extent : 1.0;
  if (!s.scene) {
    for (const r of s.robots) if (r.pose) half = Math.max(half, Math.abs(r.pose[0]) + 0.2, Math.abs(r.pose[1]) + 0.2);
  }
  const scale = (Math.min(w, h) - 20) / (2 * half);
  const X = (x) => w / 2 + x * scale, Y = (y) => h / 2 - y * scale;
  ctx.strokeStyle = "#333"; ctx.lineWidth = 2;
  ctx.strokeRect(X(-half), Y(half), 2 * half * scale, 2 * half * scale);
  if (s.target) {
    ctx.fillStyle = "#3cb44b33"; ctx.strokeStyle = "#3cb44b";
    ctx.beginPath(); ctx.arc(X(s.target[0]), Y(s.target[1]), s.target[2] * scale, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
  }
  if (s.scene) {
    ctx.fillStyle = "#777";
    for (const o of s.scene.obstacles) {
      if (o.kind === "circle") { ctx.beginPath(); ctx.arc(X(o.x), Y(o.y), o.r * scale, 0, 2 * Math.PI); ctx.fill(); }
      else ctx.fillRect(X(o.x - o.hx), Y(o.y + o.hy), 2 * o.hx * scale, 2 * o.hy * scale);
    }
  }
  if (s.prey) {
    ctx.fillStyle = "#e6194b";
    ctx.beginPath(); ctx.arc(X(s.prey[0]), Y(s.prey[1]), 0.03 * scale + 3, 0, 2 * Math.PI); ctx.fill();
  }
  const radius = (s.scene ? s.scene.robot_radius : 0.037) * scale;
  for (const r of s.robots) {
    if (!r.pose) continue;
    ctx.strokeStyle = "#4363d866"; ctx.lineWidth = 1.5; ctx.beginPath();
    r.trail.forEach((p, i) => (i ? ctx.lineTo(X(p[0]), Y(p[1])) : ctx.moveTo(X(p[0]), Y(p[1]))));
    ctx.stroke();
  }
  for (const r of s.robots) {
    if (!r.pose) continue;
    const [x, y, th] = r.pose, cx = X(x), cy = Y(y);
    if (r.filtering) {
      ctx.fillStyle = "#ffd50066"; ctx.beginPath(); ctx.arc(cx, cy, radius * 1.9, 0, 2 * Math.PI); ctx.fill();
    }
    ctx.fillStyle = r.mode === "stopped" ? "#b00020" : r.mode === "running" ? "#4363d8" : "#999";
    ctx.beginPath(); ctx.arc(cx, cy, radius, 0, 2 * Math.PI); ctx.fill();
    ctx.strokeStyle = "#fff"; ctx.lineWidth = 2; ctx.beginPath(); ctx.moveTo(cx, cy);
    ctx.lineTo(cx + Math.cos(th) * radius, cy - Math.sin(th) * radius); ctx.stroke();
    r.classes.forEach((c, i) => {
      ctx.fillStyle = classColour(c);
      ctx.fillRect(cx + radius + 2 + i * 6, cy - radius, 5, 5);
    });
    ctx.fillStyle = "#222"; ctx.font = "11px system-ui";
    ctx.fillText(r.id, cx - radius, cy + radius + 11);
  }
}

function panel(s) {
  $("swarm").textContent = s.swarm;
  const done = s.episodes.filter((e) => e.success).length;
  $("summary").innerHTML =
    `${esc(s.scene ? s.scene.task : "no scene yet")} · ${esc(s.source || "no poses yet")}<br>` +
    `episode ${s.episode}, tick ${s.step} · steps so far ${s.steps_total} · contacts ${s.contacts_episode} (all ${s.contacts_total})<br>` +
    `episodes finished ${s.episodes.length}, completed ${done}` + (s.dropped ? ` · dropped messages ${s.dropped}` : "");
  $("robots").tBodies[0].innerHTML = s.robots.map((r) =>
    `<tr class="${r.filtering ? "filtering" : ""}"><td>${esc(r.id)}</td>` +
    `<td class="${r.mode}">${esc(r.mode)}${r.reason ? ": " + esc(r.reason) : ""}${r.late ? " (late)" : ""}</td>` +
    `<td>${r.interventions}</td>` +
    `<td>${r.latency_ms ? r.latency_ms[0].toFixed(1) + " / " + r.latency_ms[1].toFixed(1) : "-"}</td>` +
    `<td>${r.classes.map((c) => `<span class="swatch" style="background:${classColour(c)}" title="class ${c}"></span>`).join("")}</td></tr>`
  ).join("");
  $("agreement").textContent = s.agreement.length
    ? "agreement per layer: " + s.agreement.map((a) => (100 * a).toFixed(0) + " %").join(", ") : "";
  $("episodes").tBodies[0].innerHTML = s.episodes.slice().reverse().map((e) =>
    `<tr><td>${e.episode}</td><td>${e.steps}</td><td>${e.success ? "yes" : "no"}</td><td>${e.collisions}</td><td>${e.late_ticks}</td></tr>`
  ).join("");
}

let modelsTimer = null;
async function loadModels() {
  try {
    const res = await fetch("/api/models");
    const body = await res.json();
    if (!res.ok) { $("models").textContent = body.error || res.statusText; return; }
    const rows = body.map((m) =>
      `<tr class="${m.active ? "active" : ""}"><td>${esc(m.name)}</td><td>${esc(m.version)}</td><td>${esc(m.state)}</td>` +
      `<td>${m.active ? "active" : `<button id="activate-${esc(m.name)}-${esc(m.version)}" data-name="${esc(m.name)}" data-version="${esc(m.version)}">activate</button>`}</td></tr>`
    ).join("");
    $("models").innerHTML = `<table><tbody>${rows}</tbody></table><button id="rollback">roll back</button>`;
    for (const b of $("models").querySelectorAll("button[data-name]")) {
      b.onclick = () => act("/api/activate", { name: b.dataset.name, version: b.dataset.version });
    }
    $("rollback").onclick = () => act("/api/rollback", null);
    window.hcswarm.modelsLoaded += 1;
  } catch (e) {
    $("models").textContent = "the view did not answer: " + e;
  }
}

async function act(path, body) {
  $("model-error").textContent = "";
  try {
    const res = await fetch(path, {
      method: "POST",
      headers: { "content-type": "application/json", "x-hcswarm-view": "1" },
      body: body ? JSON.stringify(body) : "{}",
    });
    const answer = await res.json().catch(() => ({}));
    if (!res.ok) $("model-error").textContent = `refused (${res.status}): ${answer.error || res.statusText}`;
  } catch (e) {
    $("model-error").textContent = "the view did not answer: " + e;
  }
  loadModels();
}

function connect() {
  const events = new EventSource("/events");
  events.onopen = () => { $("conn").textContent = "live"; $("conn").className = "running"; };
  events.onerror = () => { $("conn").textContent = "reconnecting"; $("conn").className = "stopped"; };
  events.onmessage = (e) => {
    const s = JSON.parse(e.data);
    window.hcswarm.state = s;
    window.hcswarm.frames += 1;
    draw(s);
    panel(s);
    if (s.admin && modelsTimer === null) { loadModels(); modelsTimer = setInterval(loadModels, 2000); }
  };
}
connect();
