// The plan view: the arm and the task board from above and from the front, on a 2D canvas.
// What a console shows when WebGL is drawn in software (docs/PAGES.md): a few shapes per frame, redrawn
// only when a snapshot moved something and at most MAX_HZ a second. The static scene (DH rows, workspace,
// boards) comes from GET /api/teleop/plan; the pose from the loop's snapshots (/ws/state).
"use strict";

const planView = (() => {
  const MAX_HZ = 12;
  const TRAIL_S = 3;

  // standard DH: T = Rz(theta) Tz(d) Tx(a) Rx(alpha), as app/sim/irb120.py; 4x4 row-major in flat arrays
  function dh([a, alpha, d, offset], q) {
    const th = offset + q, ct = Math.cos(th), st = Math.sin(th), ca = Math.cos(alpha), sa = Math.sin(alpha);
    return [ct, -st * ca, st * sa, a * ct, st, ct * ca, -ct * sa, a * st, 0, sa, ca, d, 0, 0, 0, 1];
  }
  function mul(A, B) {
    const C = new Array(16).fill(0);
    for (let i = 0; i < 4; i++) for (let k = 0; k < 4; k++) {
      const a = A[4 * i + k];
      if (a !== 0) for (let j = 0; j < 4; j++) C[4 * i + j] += a * B[4 * k + j];
    }
    return C;
  }
  // the joint frames' origins in the world, base to flange (the base turned by base_yaw_rad about z)
  function jointPoints(arm, q) {
    const c = Math.cos(arm.base_yaw_rad), s = Math.sin(arm.base_yaw_rad);
    let T = [c, -s, 0, 0, s, c, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1];
    const points = [[0, 0, 0]];
    arm.dh.forEach((row, i) => { T = mul(T, dh(row, q[i] || 0)); points.push([T[3], T[7], T[11]]); });
    return points;
  }

  function create(canvas, scene) {
    const ws = scene.workspace;
    // top: x right, y up (away from the subject); front: x right, z up (as the subject sees the boards)
    const top = { u: 0, v: 1, lo: [Math.min(ws.lo[0], -120), Math.min(ws.lo[1], -120)], hi: [Math.max(ws.hi[0], 120), ws.hi[1] + 20], label: "Top" };
    const front = { u: 0, v: 2, lo: [top.lo[0], Math.min(ws.lo[2], 0) - 20], hi: [top.hi[0], Math.max(ws.hi[2], 640)], label: "Front" };
    let snap = null, board = { task: "peg", key: 0 }, dirty = false, pending = false, last = 0, draws = 0;
    const trail = [], trailT = [];
    const ctx = canvas.getContext("2d");

    function resize() {
      const dpr = Math.min(window.devicePixelRatio || 1, 2);
      canvas.width = Math.max(1, Math.round(canvas.clientWidth * dpr));
      canvas.height = Math.max(1, Math.round(canvas.clientHeight * dpr));
      dirty = true; schedule();
    }
    // one frame pending at a time, no sooner than 1/MAX_HZ after the last one
    function schedule() {
      if (!dirty || pending) return;
      pending = true;
      setTimeout(() => requestAnimationFrame(() => { pending = false; last = performance.now(); dirty = false; draw(); }),
        Math.max(0, last + 1000 / MAX_HZ - performance.now()));
    }

    // a panel: the view's box mapped into (x0, y0, w, h) pixels, equal scale on both axes
    function panel(view, x0, y0, w, h) {
      const pad = 18 * (canvas.width / Math.max(canvas.clientWidth, 1));
      const sx = (w - 2 * pad) / (view.hi[0] - view.lo[0]), sy = (h - 2 * pad) / (view.hi[1] - view.lo[1]);
      const k = Math.min(sx, sy);
      const ox = x0 + w / 2 - k * (view.lo[0] + view.hi[0]) / 2, oy = y0 + h / 2 + k * (view.lo[1] + view.hi[1]) / 2;
      return { view, k, at: p => [ox + k * p[view.u], oy - k * p[view.v]], x0, y0, w, h };
    }
    function line(P, pts, style, width) {
      if (pts.length < 2) return;
      ctx.beginPath(); pts.forEach((p, i) => { const [x, y] = P.at(p); i ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
      ctx.strokeStyle = style; ctx.lineWidth = width; ctx.stroke();
    }
    function box(P, lo, hi, fill, stroke) {
      const [x1, y1] = P.at(lo), [x2, y2] = P.at(hi);
      const x = Math.min(x1, x2), y = Math.min(y1, y2), w = Math.abs(x2 - x1), h = Math.abs(y2 - y1);
      if (fill) { ctx.fillStyle = fill; ctx.fillRect(x, y, w, h); }
      if (stroke) { ctx.strokeStyle = stroke; ctx.lineWidth = 1; ctx.strokeRect(x, y, w, h); }
    }

    function drawBoard(P, run) {
      if (board.task === "wire") {
        const wire = scene.wire[board.key];
        if (!wire) return;
        wire.plates_mm.forEach(([lo, hi]) => box(P, lo, hi, "#c9d3dc", "#7a8a99"));
        const touching = run && run.alarm;
        line(P, wire.points_mm, touching ? "#c62828" : "#5d4037", Math.max(2, wire.wire_diameter_mm * P.k));
        return;
      }
      const b = scene.peg[board.key] || scene.peg[0];
      if (!b) return;
      const [cx, cy] = b.centre_mm, [sx, sy, sz] = b.plate_size_mm;
      box(P, [cx - sx / 2, cy - sy / 2, b.top_z_mm - sz], [cx + sx / 2, cy + sy / 2, b.top_z_mm], "#e4d8c4", "#a08c6c");
      const leds = run && run.leds ? run.leds : [];
      b.pegs.forEach((peg, i) => {
        const r = b.button_diameter_mm / 2, on = leds[i] === "on" || leds[i] === true;
        const color = on ? "#2e7d32" : "#9e9e9e";
        if (P.view.v === 1) {
          const [x, y] = P.at([peg.x_mm, peg.y_mm, 0]);
          ctx.beginPath(); ctx.arc(x, y, Math.max(2, r * P.k), 0, 2 * Math.PI);
          ctx.fillStyle = color; ctx.fill();
        } else {
          const pr = b.peg_diameter_mm / 2;
          box(P, [peg.x_mm - pr, peg.y_mm, b.top_z_mm], [peg.x_mm + pr, peg.y_mm, peg.button_top_z_mm - b.button_height_mm], "#bcaaa4", null);
          box(P, [peg.x_mm - r, peg.y_mm, peg.button_top_z_mm - b.button_height_mm], [peg.x_mm + r, peg.y_mm, peg.button_top_z_mm], color, null);
        }
      });
    }

    function drawPanel(P, points, tcp, run) {
      ctx.save();
      ctx.beginPath(); ctx.rect(P.x0, P.y0, P.w, P.h); ctx.clip();
      ctx.fillStyle = "#f4f6f8"; ctx.fillRect(P.x0, P.y0, P.w, P.h);
      ctx.setLineDash([4, 4]); box(P, ws.lo, ws.hi, null, "#90a4ae"); ctx.setLineDash([]);
      drawBoard(P, run);
      line(P, trail, "rgba(31,95,153,0.45)", 1.5);
      if (points) {
        line(P, points, "#e65100", Math.max(3, 14 * P.k));
        points.forEach(p => { const [x, y] = P.at(p); ctx.beginPath(); ctx.arc(x, y, Math.max(2, 6 * P.k), 0, 2 * Math.PI); ctx.fillStyle = "#424242"; ctx.fill(); });
        line(P, [points[points.length - 1], tcp], "#616161", Math.max(2, 4 * P.k));
      }
      if (tcp) { const [x, y] = P.at(tcp); ctx.beginPath(); ctx.arc(x, y, 4, 0, 2 * Math.PI); ctx.fillStyle = "#1f5f99"; ctx.fill(); }
      ctx.fillStyle = "#37474f"; ctx.font = `${Math.round(12 * canvas.width / Math.max(canvas.clientWidth, 1))}px system-ui, sans-serif`;
      ctx.fillText(P.view.label, P.x0 + 8, P.y0 + 16 * canvas.width / Math.max(canvas.clientWidth, 1));
      ctx.restore();
    }

    function draw() {
      const W = canvas.width, H = canvas.height;
      ctx.clearRect(0, 0, W, H);
      const run = snap && snap.run;
      const points = snap && snap.q_rad ? jointPoints(scene.arm, snap.q_rad) : null;
      const tcp = snap && snap.tcp_mm;
      const gap = Math.round(W * 0.01);
      drawPanel(panel(top, 0, 0, (W - gap) / 2, H), points, tcp, run);
      drawPanel(panel(front, (W + gap) / 2, 0, (W - gap) / 2, H), points, tcp, run);
      if (snap && snap.safety && snap.safety.stopped) {
        ctx.strokeStyle = snap.safety.estop ? "#b71c1c" : "#ef6c00"; ctx.lineWidth = 4; ctx.strokeRect(2, 2, W - 4, H - 4);
      }
      canvas.dataset.draws = String(++draws);
      if (points) canvas.dataset.flange = JSON.stringify(points[points.length - 1].map(v => Math.round(v * 100) / 100));
      canvas.dataset.board = `${board.task}:${board.key}`;
    }

    function update(next) {
      snap = next;
      const run = next.run;
      if (run && run.task === "wire" && run.wire_path) board = { task: "wire", key: run.wire_path };
      else if (run && run.task === "peg") board = { task: "peg", key: run.arrangement || 0 };
      if (next.tcp_mm) {
        const t = next.t_ns / 1e9;
        trail.push(next.tcp_mm); trailT.push(t);
        while (trailT.length && trailT[0] < t - TRAIL_S) { trail.shift(); trailT.shift(); }
      }
      dirty = true; schedule();
    }

    window.addEventListener("resize", resize);
    resize();
    return { update, resize };
  }

  return { create };
})();
