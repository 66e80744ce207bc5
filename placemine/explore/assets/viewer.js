// placemine photo viewer (a model page): Photo Tourism's browsing (Snavely, Seitz & Szeliski 2006)
// and Finding Paths' sequences (Snavely et al. 2008) over the data block's "viewer" entry, written
// by placemine/explore/viewer.py. The view is a pinhole camera drawn on a canvas: the model's
// points, then each shown photo at its frustum (the plane at its points' median depth), so from a
// photo's own camera its photo covers exactly its points. Text from files is set as text only.
(function () {
  "use strict";
  var data = JSON.parse(document.getElementById("pm-data").textContent);
  var V = data.viewer;
  window.placemineViewerReady = false;
  if (!V) return;
  var cams = V.cams, nCams = cams.image_id.length, rowOf = {};
  cams.image_id.forEach(function (id, r) { rowOf[String(id)] = r; });
  var canvas = document.getElementById("pv-canvas");
  var ctx = canvas.getContext("2d");
  var CW = canvas.width, CH = canvas.height, NEAR = 1e-6, GRID = 8, BG = [17, 17, 17];
  var layer = document.createElement("canvas");
  layer.width = CW; layer.height = CH;
  var layerCtx = layer.getContext("2d");

  function el(tag, cls, text) {
    var e = document.createElement(tag);
    if (cls) e.className = cls;
    if (text !== undefined && text !== null) e.textContent = String(text);
    return e;
  }
  function photoPath(id) { var p = data.photos[String(id)]; return p ? p.path : String(id); }

  // --- small linear algebra (rotations are cam_from_world, row-major 3x3) -----------------------
  function rot(r) { return cams.rotation.slice(9 * r, 9 * r + 9); }
  function centre(r) { return cams.centre.slice(3 * r, 3 * r + 3); }
  function quatFromMat(m) {  // (w, x, y, z) of a rotation matrix (Shepperd's method)
    var t = m[0] + m[4] + m[8], w, x, y, z, s;
    if (t > 0) { s = Math.sqrt(t + 1) * 2; w = s / 4; x = (m[7] - m[5]) / s; y = (m[2] - m[6]) / s; z = (m[3] - m[1]) / s; }
    else if (m[0] > m[4] && m[0] > m[8]) { s = Math.sqrt(1 + m[0] - m[4] - m[8]) * 2; w = (m[7] - m[5]) / s; x = s / 4; y = (m[1] + m[3]) / s; z = (m[2] + m[6]) / s; }
    else if (m[4] > m[8]) { s = Math.sqrt(1 + m[4] - m[0] - m[8]) * 2; w = (m[2] - m[6]) / s; x = (m[1] + m[3]) / s; y = s / 4; z = (m[5] + m[7]) / s; }
    else { s = Math.sqrt(1 + m[8] - m[0] - m[4]) * 2; w = (m[3] - m[1]) / s; x = (m[2] + m[6]) / s; y = (m[5] + m[7]) / s; z = s / 4; }
    var n = Math.hypot(w, x, y, z);
    return [w / n, x / n, y / n, z / n];
  }
  function matFromQuat(q) {
    var w = q[0], x = q[1], y = q[2], z = q[3];
    return [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)];
  }
  function slerp(a, b, t) {
    var d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
    if (d < 0) { b = b.map(function (v) { return -v; }); d = -d; }
    if (d > 0.9995) {
      var q = a.map(function (v, i) { return v + t * (b[i] - v); }), n = Math.hypot.apply(null, q);
      return q.map(function (v) { return v / n; });
    }
    var th = Math.acos(d), s = Math.sin(th), wa = Math.sin((1 - t) * th) / s, wb = Math.sin(t * th) / s;
    return a.map(function (v, i) { return wa * v + wb * b[i]; });
  }
  function lerp(a, b, t) { return a + t * (b - a); }

  // --- cameras of the view: a photo's camera framed in the canvas ----------------------------------
  function photoScale(r) { return Math.min(CW / cams.width[r], CH / cams.height[r]); }
  function photoView(r) {
    var s = photoScale(r);
    return {c: centre(r), q: quatFromMat(rot(r)), f: cams.focal_px[r] * s,
            px: CW / 2 + (cams.cx_px[r] - cams.width[r] / 2) * s, py: CH / 2 + (cams.cy_px[r] - cams.height[r] / 2) * s};
  }
  function blend(a, b, t) {
    return {c: [0, 1, 2].map(function (i) { return lerp(a.c[i], b.c[i], t); }), q: slerp(a.q, b.q, t),
            f: lerp(a.f, b.f, t), px: lerp(a.px, b.px, t), py: lerp(a.py, b.py, t)};
  }

  // --- the points (the 3D figure's, already in this frame) ----------------------------------------
  var pts = {x: [], y: [], z: [], col: []};
  var fig3d = (data.figures || {}).model3d;
  if (fig3d) {
    var tr = fig3d.data.find(function (t) { return t.name === "points"; });
    if (tr) {
      pts.x = tr.x; pts.y = tr.y; pts.z = tr.z;
      var colours = (tr.marker || {}).color || [];
      pts.col = new Uint32Array(pts.x.length);
      for (var i = 0; i < pts.x.length; i++) {  // "#rrggbb" as an ABGR pixel (little-endian canvas)
        var h = typeof colours[i] === "string" ? parseInt(colours[i].slice(1), 16) : 0x999999;
        pts.col[i] = (0xff000000 | ((h & 0xff) << 16) | (h & 0xff00) | ((h >> 16) & 0xff)) >>> 0;
      }
    }
  }

  // --- photos (thumbnails) -------------------------------------------------------------------------
  var images = {};
  function photoImage(id) {
    var key = String(id);
    if (images[key]) return images[key];
    var p = data.photos[key], im = new Image();
    images[key] = im;
    if (p && p.thumb) { im.onload = function () { render(); }; im.src = "thumbs/" + p.thumb; }
    return im;
  }
  function ready(im) { return im && im.complete && im.naturalWidth > 0; }

  function drawTriangle(im, s0, s1, s2, t0, t1, t2) {
    // the affine map taking texture (u, v) to screen (x, y) on one triangle
    var du1 = t1[0] - t0[0], dv1 = t1[1] - t0[1], du2 = t2[0] - t0[0], dv2 = t2[1] - t0[1];
    var det = du1 * dv2 - du2 * dv1;
    if (Math.abs(det) < 1e-12) return;
    var dx1 = s1[0] - s0[0], dy1 = s1[1] - s0[1], dx2 = s2[0] - s0[0], dy2 = s2[1] - s0[1];
    var a = (dx1 * dv2 - dx2 * dv1) / det, c = (dx2 * du1 - dx1 * du2) / det;
    var b = (dy1 * dv2 - dy2 * dv1) / det, d = (dy2 * du1 - dy1 * du2) / det;
    var e = s0[0] - a * t0[0] - c * t0[1], f = s0[1] - b * t0[0] - d * t0[1];
    // grow the clip a little about its centroid so neighbouring triangles leave no seam
    var cx = (s0[0] + s1[0] + s2[0]) / 3, cy = (s0[1] + s1[1] + s2[1]) / 3;
    function g(p) { var dx = p[0] - cx, dy = p[1] - cy, n = Math.hypot(dx, dy) || 1; return [p[0] + 0.7 * dx / n, p[1] + 0.7 * dy / n]; }
    var g0 = g(s0), g1 = g(s1), g2 = g(s2);
    var ctx = layerCtx;
    ctx.save();
    ctx.beginPath(); ctx.moveTo(g0[0], g0[1]); ctx.lineTo(g1[0], g1[1]); ctx.lineTo(g2[0], g2[1]); ctx.closePath();
    ctx.clip();
    ctx.transform(a, b, c, d, e, f);
    ctx.drawImage(im, 0, 0);
    ctx.restore();
  }

  function projector(v) {
    var m = matFromQuat(v.q), c = v.c;
    return function (X) {
      var x = X[0] - c[0], y = X[1] - c[1], z = X[2] - c[2];
      var zc = m[6] * x + m[7] * y + m[8] * z;
      if (zc <= NEAR) return null;
      return [v.f * (m[0] * x + m[1] * y + m[2] * z) / zc + v.px, v.f * (m[3] * x + m[4] * y + m[5] * z) / zc + v.py];
    };
  }

  function drawPhoto(r, v, alpha, exact) {
    var im = photoImage(cams.image_id[r]);
    if (!ready(im) || alpha <= 0) return;
    ctx.globalAlpha = alpha;
    if (exact) {  // standing at the photo's own camera: its frame, letterboxed
      var s = photoScale(r), w = cams.width[r] * s, h = cams.height[r] * s;
      ctx.drawImage(im, (CW - w) / 2, (CH - h) / 2, w, h);
      ctx.globalAlpha = 1;
      return;
    }
    var d = cams.depth[r];
    if (d === null) { ctx.globalAlpha = 1; return; }
    var m = rot(r), c = centre(r), f = cams.focal_px[r], W = cams.width[r], H = cams.height[r];
    // the triangles are drawn opaque on a layer of their own, then the layer at the photo's
    // alpha: overlapping triangle edges would otherwise show as seams while photos cross-fade
    layerCtx.clearRect(0, 0, CW, CH);
    var proj = projector(v), grid = [];
    for (var j = 0; j <= GRID; j++) {
      for (var i = 0; i <= GRID; i++) {
        var u = i / GRID * W, w2 = j / GRID * H, rx = (u - cams.cx_px[r]) / f, ry = (w2 - cams.cy_px[r]) / f;
        // world point: C + d R^T (rx, ry, 1)
        var X = [c[0] + d * (m[0] * rx + m[3] * ry + m[6]), c[1] + d * (m[1] * rx + m[4] * ry + m[7]),
                 c[2] + d * (m[2] * rx + m[5] * ry + m[8])];
        grid.push({s: proj(X), t: [i / GRID * im.naturalWidth, j / GRID * im.naturalHeight]});
      }
    }
    for (var jj = 0; jj < GRID; jj++) {
      for (var ii = 0; ii < GRID; ii++) {
        var k = jj * (GRID + 1) + ii, p00 = grid[k], p10 = grid[k + 1], p01 = grid[k + GRID + 1], p11 = grid[k + GRID + 2];
        if (p00.s && p10.s && p11.s) drawTriangle(im, p00.s, p10.s, p11.s, p00.t, p10.t, p11.t);
        if (p00.s && p11.s && p01.s) drawTriangle(im, p00.s, p11.s, p01.s, p00.t, p11.t, p01.t);
      }
    }
    ctx.drawImage(layer, 0, 0);
    ctx.globalAlpha = 1;
  }

  // --- state and drawing ---------------------------------------------------------------------------
  var S = {row: null, view: null, layers: [], busy: false, played: [], drawn: null, highlight: null, frames: 0};

  function photoRect(r) {  // the resting photo's frame on the canvas: x0, y0, scale
    var s = photoScale(r);
    return [(CW - cams.width[r] * s) / 2, (CH - cams.height[r] * s) / 2, s];
  }
  function drawBox(r, box, colour, label) {
    var pr = photoRect(r), x0 = pr[0] + box[0] * pr[2], y0 = pr[1] + box[1] * pr[2];
    var w = (box[2] - box[0]) * pr[2], h = (box[3] - box[1]) * pr[2];
    ctx.lineWidth = 2; ctx.strokeStyle = colour; ctx.strokeRect(x0, y0, w, h);
    if (label) {
      ctx.font = "13px system-ui, sans-serif";
      var tw = ctx.measureText(label).width;
      ctx.fillStyle = colour; ctx.fillRect(x0, Math.max(0, y0 - 18), tw + 8, 18);
      ctx.fillStyle = "#000"; ctx.fillText(label, x0 + 4, Math.max(13, y0 - 5));
    }
  }

  function render() {
    if (!S.view) return;
    var img = ctx.createImageData(CW, CH), buf = new Uint32Array(img.data.buffer);
    buf.fill((0xff000000 | (BG[2] << 16) | (BG[1] << 8) | BG[0]) >>> 0);
    var v = S.view, m = matFromQuat(v.q), c = v.c, n = pts.x.length;
    for (var i = 0; i < n; i++) {
      var x = pts.x[i] - c[0], y = pts.y[i] - c[1], z = pts.z[i] - c[2];
      var zc = m[6] * x + m[7] * y + m[8] * z;
      if (zc <= NEAR) continue;
      var u = Math.round(v.f * (m[0] * x + m[1] * y + m[2] * z) / zc + v.px);
      var w = Math.round(v.f * (m[3] * x + m[4] * y + m[5] * z) / zc + v.py);
      if (u < 0 || w < 0 || u >= CW - 1 || w >= CH - 1) continue;
      var k = w * CW + u;
      buf[k] = buf[k + 1] = buf[k + CW] = buf[k + CW + 1] = pts.col[i];
    }
    ctx.putImageData(img, 0, 0);
    S.layers.forEach(function (L) { drawPhoto(L.row, v, L.alpha, L.exact); });
    if (!S.busy && S.row !== null) {
      var id = String(cams.image_id[S.row]);
      ((V.annotations || {})[id] || []).forEach(function (a) { drawBox(S.row, a.box, "#ffd54f", a.label); });
      if (S.highlight && String(S.highlight.image_id) === id) drawBox(S.row, S.highlight.box, "#4fc3f7", "photos-of");
      if (S.drawn && String(S.drawn.image_id) === id) drawBox(S.row, S.drawn.box, "#4fc3f7", null);
    }
    S.frames++;
  }

  function rest(r) {
    S.row = r; S.view = photoView(r); S.layers = [{row: r, alpha: 1, exact: true}]; S.busy = false;
    render(); updateControls();
  }

  // plotly's overview stands at the camera too (its field of view is fixed at 45 degrees, so
  // the photo view above is the exact one): plotly's scene coordinates put each axis's range
  // at [-aspect / 2, aspect / 2]
  function plotlyCamera(r) {
    var gd = document.getElementById("model3d");
    if (!gd || !gd.layout || !gd.layout.scene || !window.Plotly) return null;
    var sc = gd.layout.scene, ax = [sc.xaxis, sc.yaxis, sc.zaxis], asp = sc.aspectratio || {x: 1, y: 1, z: 1};
    var a = [asp.x, asp.y, asp.z];
    if (!ax.every(function (x) { return x && x.range; })) return null;
    var span = ax.map(function (x) { return x.range[1] - x.range[0]; });
    function pos(X) { return [0, 1, 2].map(function (i) { return a[i] * (X[i] - (ax[i].range[0] + ax[i].range[1]) / 2) / span[i]; }); }
    function dir(D) { return [0, 1, 2].map(function (i) { return a[i] * D[i] / span[i]; }); }
    var m = rot(r), c = centre(r), d = cams.depth[r] || 1;
    var eye = pos(c), at = pos([c[0] + d * m[6], c[1] + d * m[7], c[2] + d * m[8]]), up = dir([-m[3], -m[4], -m[5]]);
    var xyz = function (v) { return {x: v[0], y: v[1], z: v[2]}; };
    var cam = {eye: xyz(eye), center: xyz(at), up: xyz(up)};
    Plotly.relayout(gd, {"scene.camera": cam});
    return cam;
  }

  function viewFrom(id) {
    var r = rowOf[String(id)];
    if (r === undefined) throw new Error("not a registered photo of this model: " + id);
    S.played.push(Number(id));
    rest(r);
    if (window.placemineShowCamera) window.placemineShowCamera(cams.image_id[r], true);
    if (!S.playing) S.plotly = plotlyCamera(r);
    return Promise.resolve(Number(id));
  }

  var DURATION_MS = 900;  // a transition's length (placemineViewer.duration_ms overrides it)
  function goTo(id, ms) {
    var r = rowOf[String(id)];
    if (r === undefined) return Promise.reject(new Error("not a registered photo of this model: " + id));
    if (S.row === null || S.row === r) return viewFrom(id);
    var from = S.view, to = photoView(r), r0 = S.row, dur = ms !== undefined ? ms : (window.placemineViewer || {}).duration_ms || DURATION_MS;
    S.busy = true; S.row = null; updateControls();
    return new Promise(function (resolve) {
      var t0 = performance.now();
      function frame(now) {
        var t = Math.min(1, (now - t0) / Math.max(dur, 1)), e = t * t * (3 - 2 * t);  // ease in and out
        S.view = blend(from, to, e);
        // cross-fade: the old photo fades out as the new one fades in, each at its own frustum
        S.layers = [{row: r0, alpha: 1 - e, exact: false}, {row: r, alpha: e, exact: false}];
        render();
        if (t < 1) { requestAnimationFrame(frame); return; }
        viewFrom(id).then(resolve);
      }
      requestAnimationFrame(frame);
    });
  }

  // --- related views: the arrows -------------------------------------------------------------------
  var RELATIONS = [["left", "\u2190 left"], ["right", "right \u2192"], ["up", "\u2191 up"], ["down", "\u2193 down"],
                   ["closer", "closer"], ["wider", "wider"], ["similar", "similar"]];
  function related(id) { return (V.related || {})[String(id)] || {}; }
  function step(relation, ms) {
    if (S.row === null) return Promise.reject(new Error("no photo in view"));
    var to = (related(cams.image_id[S.row])[relation] || [])[0];
    if (to === undefined) return Promise.resolve(null);
    return goTo(to, ms);
  }

  // --- paths: Dijkstra over the path graph's edges and costs (sfm.paths.path_edges) ---------------
  function dijkstra(n, g, start, goal) {  // rows of the cheapest path over edges {a, b, cost}, or null
    var adj = [], r, e;
    for (r = 0; r < n; r++) adj.push([]);
    for (e = 0; e < g.a.length; e++) { adj[g.a[e]].push([g.b[e], g.cost[e]]); adj[g.b[e]].push([g.a[e], g.cost[e]]); }
    var dist = new Float64Array(n).fill(Infinity), pred = new Int32Array(n).fill(-1), done = new Uint8Array(n);
    dist[start] = 0;
    for (;;) {  // O(n^2): a model's photos are a few thousand at most
      var u = -1;
      for (var k = 0; k < n; k++) if (!done[k] && dist[k] < Infinity && (u < 0 || dist[k] < dist[u])) u = k;
      if (u < 0 || u === goal) break;
      done[u] = 1;
      adj[u].forEach(function (nb) { var d = dist[u] + nb[1]; if (d < dist[nb[0]]) { dist[nb[0]] = d; pred[nb[0]] = u; } });
    }
    if (!isFinite(dist[goal])) return null;
    var rows = [goal];
    while (rows[rows.length - 1] !== start) rows.push(pred[rows[rows.length - 1]]);
    return rows.reverse();
  }
  var graph = null;
  function pathRows(a, b) {
    if (!graph) {
      var T = {u2: Uint16Array, u4: Uint32Array}, g = V.graph;
      graph = {a: decode(g.a, T[g.rows_type]), b: decode(g.b, T[g.rows_type]), cost: decode(g.cost, Float64Array)};
    }
    return dijkstra(nCams, graph, a, b);
  }
  function pathTo(fromId, toId) {
    var rows = pathRows(rowOf[String(fromId)], rowOf[String(toId)]);
    return rows ? rows.map(function (r) { return cams.image_id[r]; }) : null;
  }
  function play(ids, ms) {
    S.played = [];
    S.playing = true;  // the overview follows at the end, not at every photo (each redraw is slow)
    var p = viewFrom(ids[0]);
    ids.slice(1).forEach(function (id) { p = p.then(function () { return goTo(id, ms); }); });
    return p.then(function () {
      S.playing = false;
      S.plotly = plotlyCamera(S.row);
      return S.played.slice();
    });
  }

  // --- photos-of a drawn box: sfm.views.photos_of's formula over the shipped observations --------
  var M = null, COLS = 23;
  function decode(b64, Type) {
    var s = atob(b64), u8 = new Uint8Array(s.length);
    for (var i = 0; i < s.length; i++) u8[i] = s.charCodeAt(i);
    return new Type(u8.buffer);
  }
  function loadViews() {
    if (M) return Promise.resolve(M);
    return new Promise(function (resolve, reject) {
      var done = function () {
        var raw = (window.placemineViews || {})[V.reconstruction_id];
        if (!raw) { reject(new Error("the model's views file did not load")); return; }
        var T = {u2: Uint16Array, u4: Uint32Array};
        var cm = decode(raw.cams, Float64Array), counts = decode(raw.counts, T[raw.counts_type]);
        var rows = decode(raw.rows, T[raw.rows_type]), start = new Uint32Array(raw.n_points + 1);
        for (var p = 0; p < raw.n_points; p++) start[p + 1] = start[p] + counts[p];
        var own = [];  // per camera row its observed points, ascending
        for (var r = 0; r < raw.n_cams; r++) own.push([]);
        for (p = 0; p < raw.n_points; p++) for (var k = start[p]; k < start[p + 1]; k++) own[rows[k]].push(p);
        M = {cams: cm, n: raw.n_cams, xyz: decode(raw.xyz, Float64Array), start: start, rows: rows, own: own,
             rowOf: {}};
        for (r = 0; r < M.n; r++) M.rowOf[String(cm[COLS * r + 22])] = r;
        resolve(M);
      };
      if (window.placemineViews && window.placemineViews[V.reconstruction_id]) { done(); return; }
      var s = document.createElement("script");
      s.src = V.views_src; s.onload = done;
      s.onerror = function () { reject(new Error("cannot load " + V.views_src)); };
      document.head.appendChild(s);
    });
  }
  function camOf(r) {  // a camera row of the views file (see placemine/explore/viewer.py)
    var o = COLS * r, c = M.cams;
    return {R: c.slice(o, o + 9), t: c.slice(o + 9, o + 12), C: c.slice(o + 12, o + 15), f: c[o + 15], cx: c[o + 16],
            cy: c[o + 17], k1: c[o + 18], k2: c[o + 19], w: c[o + 20], h: c[o + 21], id: c[o + 22]};
  }
  function projectPt(c, X) {  // sfm.views.project: file pixels and depth
    var x = c.R[0] * X[0] + c.R[1] * X[1] + c.R[2] * X[2] + c.t[0];
    var y = c.R[3] * X[0] + c.R[4] * X[1] + c.R[5] * X[2] + c.t[1];
    var z = c.R[6] * X[0] + c.R[7] * X[1] + c.R[8] * X[2] + c.t[2];
    var u = x / z, v = y / z, r2 = u * u + v * v, d = 1 + c.k1 * r2 + c.k2 * r2 * r2;
    return [c.f * u * d + c.cx, c.f * v * d + c.cy, z];
  }
  function pt(p) { return [M.xyz[3 * p], M.xyz[3 * p + 1], M.xyz[3 * p + 2]]; }
  function smallestEigenvector(A) {  // Jacobi on a symmetric 3x3: (eigenvalues ascending, vector of the least)
    var a = A.map(function (r) { return r.slice(); }), V3 = [[1, 0, 0], [0, 1, 0], [0, 0, 1]];
    for (var sweep = 0; sweep < 50; sweep++) {
      var off = Math.abs(a[0][1]) + Math.abs(a[0][2]) + Math.abs(a[1][2]);
      if (off < 1e-300) break;
      [[0, 1], [0, 2], [1, 2]].forEach(function (pq) {
        var p = pq[0], q = pq[1];
        if (Math.abs(a[p][q]) < 1e-300) return;
        var th = (a[q][q] - a[p][p]) / (2 * a[p][q]), t = (th >= 0 ? 1 : -1) / (Math.abs(th) + Math.sqrt(th * th + 1));
        var c = 1 / Math.sqrt(t * t + 1), s = t * c;
        for (var k = 0; k < 3; k++) {  // A <- J^T A J
          var akp = a[k][p], akq = a[k][q];
          a[k][p] = c * akp - s * akq; a[k][q] = s * akp + c * akq;
        }
        for (k = 0; k < 3; k++) {
          var apk = a[p][k], aqk = a[q][k];
          a[p][k] = c * apk - s * aqk; a[q][k] = s * apk + c * aqk;
        }
        for (k = 0; k < 3; k++) {
          var vkp = V3[k][p], vkq = V3[k][q];
          V3[k][p] = c * vkp - s * vkq; V3[k][q] = s * vkp + c * vkq;
        }
      });
    }
    var ev = [0, 1, 2].sort(function (i, j) { return a[i][i] - a[j][j]; });
    return {values: ev.map(function (i) { return a[i][i]; }), vector: [V3[0][ev[0]], V3[1][ev[0]], V3[2][ev[0]]]};
  }
  function surfaceNormal(X, towards) {  // sfm.views.surface_normal
    if (X.length < 3) return null;
    var mean = [0, 0, 0];
    X.forEach(function (p) { mean[0] += p[0]; mean[1] += p[1]; mean[2] += p[2]; });
    mean = mean.map(function (v) { return v / X.length; });
    var A = [[0, 0, 0], [0, 0, 0], [0, 0, 0]];
    X.forEach(function (p) {
      var d = [p[0] - mean[0], p[1] - mean[1], p[2] - mean[2]];
      for (var i = 0; i < 3; i++) for (var j = 0; j < 3; j++) A[i][j] += d[i] * d[j];
    });
    var e = smallestEigenvector(A), s = e.values.map(function (v) { return Math.sqrt(Math.max(v, 0)); });
    if (s[1] <= 1e-9 * Math.max(s[2], 1e-300)) return null;  // singular values s0 >= s1: here ascending
    var n = e.vector, w = [towards[0] - mean[0], towards[1] - mean[1], towards[2] - mean[2]];
    return n[0] * w[0] + n[1] * w[1] + n[2] * w[2] >= 0 ? n : n.map(function (v) { return -v; });
  }
  function linspace(a, b, n) { var o = []; for (var i = 0; i < n; i++) o.push(n === 1 ? a : a + (b - a) * i / (n - 1)); return o; }

  function photosOfSync(id, box) {
    var P = V.photos_of, src = M.rowOf[String(id)];
    if (src === undefined) throw new Error("not registered in this model");
    var sc = camOf(src), x0 = +box[0], y0 = +box[1], x1 = +box[2], y1 = +box[3];
    if (!(x0 < x1 && y0 < y1)) throw new Error("a box needs X0 < X1 and Y0 < Y1");
    if (x1 <= 0 || y1 <= 0 || x0 >= sc.w || y0 >= sc.h) throw new Error("the box is outside the photo");
    // box_points: the source's observed points projecting inside the box, in front
    var inBox = M.own[src].filter(function (p) {
      var q = projectPt(sc, pt(p));
      return q[2] > 0 && q[0] >= x0 && q[0] <= x1 && q[1] >= y0 && q[1] <= y1;
    });
    var N = inBox.length;
    if (!N) return [];
    var X = inBox.map(pt), seen = {};  // camera row -> Uint8Array(N)
    inBox.forEach(function (p, j) {
      for (var k = M.start[p]; k < M.start[p + 1]; k++) {
        var r = M.rows[k];
        (seen[r] = seen[r] || new Uint8Array(N))[j] = 1;
      }
    });
    var normal = surfaceNormal(X, sc.C), mean = [0, 0, 0];
    X.forEach(function (p) { mean[0] += p[0] / N; mean[1] += p[1] / N; mean[2] += p[2] / N; });
    // box_samples: the box's centre and a grid, lifted at the depth of their nearest point
    var xs = linspace(x0, x1, P.samples_per_side), ys = linspace(y0, y1, P.samples_per_side), g = [[(x0 + x1) / 2, (y0 + y1) / 2]];
    ys.forEach(function (y) { xs.forEach(function (x) { g.push([x, y]); }); });
    var pj = X.map(function (p) { return projectPt(sc, p); }), kk = Math.min(P.nearest, N);
    var spacing = Math.sqrt(Math.max(x1 - x0, 1e-9) * Math.max(y1 - y0, 1e-9) / N), samples = [], nearest = [];
    g.forEach(function (q, gi) {
      var d2 = pj.map(function (p, j) { return [(q[0] - p[0]) * (q[0] - p[0]) + (q[1] - p[1]) * (q[1] - p[1]), j]; });
      d2.sort(function (a, b) { return a[0] - b[0] || a[1] - b[1]; });
      if (gi > 0 && Math.sqrt(d2[0][0]) > 2 * spacing) return;
      var nb = d2.slice(0, kk).map(function (d) { return d[1]; }), z = pj[nb[0]][2];
      var cam = [(q[0] - sc.cx) / sc.f * z - sc.t[0], (q[1] - sc.cy) / sc.f * z - sc.t[1], z - sc.t[2]];
      samples.push([0, 1, 2].map(function (j) { return sc.R[j] * cam[0] + sc.R[3 + j] * cam[1] + sc.R[6 + j] * cam[2]; }));
      nearest.push(nb);
    });
    var out = [];
    Object.keys(seen).forEach(function (key) {
      var r = +key, c = camOf(r), sn = seen[r], n = 0, any = false;
      for (var j = 0; j < N; j++) if (sn[j]) { n++; if (projectPt(c, X[j])[2] > 0) any = true; }
      if (!any) n = 0;
      // sample_views: a sample is seen when one of its nearest points is observed and it projects inside
      var ok = 0, centreSeen = false, bx = [Infinity, Infinity, -Infinity, -Infinity];
      samples.forEach(function (s, i) {
        var q = projectPt(c, s), obs = nearest[i].some(function (j) { return sn[j]; });
        if (obs && q[2] > 0 && q[0] >= 0 && q[0] <= c.w && q[1] >= 0 && q[1] <= c.h) {
          ok++; if (i === 0) centreSeen = true;
          bx = [Math.min(bx[0], q[0]), Math.min(bx[1], q[1]), Math.max(bx[2], q[0]), Math.max(bx[3], q[1])];
        }
      });
      var share = ok / samples.length;
      if (!(n >= P.min_points && share >= P.min_fraction && (centreSeen || !P.need_centre))) return;
      var b = [Math.min(Math.max(bx[0], 0), c.w), Math.min(Math.max(bx[1], 0), c.h),
               Math.min(Math.max(bx[2], 0), c.w), Math.min(Math.max(bx[3], 0), c.h)];
      var size = Math.sqrt(Math.max(b[2] - b[0], 0) * Math.max(b[3] - b[1], 0) / (c.w * c.h));
      var frontal = 1;
      if (normal) {
        var d = [c.C[0] - mean[0], c.C[1] - mean[1], c.C[2] - mean[2]], dn = Math.max(Math.hypot(d[0], d[1], d[2]), 1e-12);
        frontal = Math.max(0, (normal[0] * d[0] + normal[1] * d[1] + normal[2] * d[2]) / dn);
      }
      out.push({image_id: c.id, score: share * Math.min(size, 1) * frontal,
                box: b.map(function (v) { return Math.round(v * 100) / 100; }), n_points: n});
    });
    out.sort(function (a, b) { return b.score - a.score || a.image_id - b.image_id; });
    out.forEach(function (h) { h.score = Math.round(h.score * 1e6) / 1e6; });  // as photos_of rounds
    return out;
  }
  function photosOf(id, box) { return loadViews().then(function () { return photosOfSync(id, box); }); }

  // --- the page's controls -------------------------------------------------------------------------
  var bar = document.getElementById("pv-arrows"), status = document.getElementById("pv-status");
  var buttons = {};
  RELATIONS.forEach(function (rl) {
    var b = el("button", null, rl[1]);
    b.type = "button"; b.dataset.relation = rl[0];
    b.addEventListener("click", function () { step(rl[0]); });
    bar.appendChild(b); buttons[rl[0]] = b;
  });
  var target = document.getElementById("pv-target"), orbitSel = document.getElementById("pv-orbit");
  cams.image_id.map(function (id) { return [photoPath(id), id]; }).sort(function (a, b) { return a[0] < b[0] ? -1 : a[0] > b[0] ? 1 : 0; })
    .forEach(function (pi) { var o = el("option", null, pi[0]); o.value = pi[1]; target.appendChild(o); });
  (V.orbits || []).forEach(function (o, k) {
    var opt = el("option", null, o.kind + " " + (k + 1) + " (" + o.photos.length + " photos, " + o.span_deg + "\u00b0)");
    opt.value = k; orbitSel.appendChild(opt);
  });
  if (!(V.orbits || []).length) { orbitSel.disabled = true; document.getElementById("pv-play-orbit").disabled = true; }
  document.getElementById("pv-play-path").addEventListener("click", function () {
    if (S.row === null) return;
    var ids = pathTo(cams.image_id[S.row], target.value);
    if (!ids) { status.textContent = "no path: no chain of well-supported steps joins the two photos"; return; }
    status.textContent = "path of " + ids.length + " photos";
    play(ids);
  });
  document.getElementById("pv-play-orbit").addEventListener("click", function () {
    var o = (V.orbits || [])[+orbitSel.value];
    if (o) play(o.photos);
  });

  function updateControls() {
    var id = S.row === null ? null : cams.image_id[S.row], rel = id === null ? {} : related(id);
    RELATIONS.forEach(function (rl) {
      var n = (rel[rl[0]] || []).length, b = buttons[rl[0]];
      b.disabled = S.busy || !n;
      b.title = n ? photoPath(rel[rl[0]][0]) : "no " + rl[0] + " view";
    });
    var title = document.getElementById("pv-photo");
    title.textContent = id === null ? "" : photoPath(id);
    var list = document.getElementById("pv-annotations");
    list.replaceChildren();
    ((V.annotations || {})[String(id)] || []).forEach(function (a) {
      list.appendChild(el("li", null, a.label + " (" + a.n_points + " points, from " + a.source + ")"));
    });
  }

  function showPhotosOf(id, box, hits) {
    var grid = document.getElementById("pv-hits");
    grid.replaceChildren();
    document.getElementById("pv-hits-title").textContent =
      hits.length + " photo" + (hits.length === 1 ? "" : "s") + " of the box, best view first";
    hits.forEach(function (h) {
      var p = data.photos[String(h.image_id)] || {}, fig = el("figure", "thumb");
      if (p.thumb) { var im = el("img"); im.src = "thumbs/" + p.thumb; im.alt = p.path; fig.appendChild(im); }
      fig.appendChild(el("figcaption", null, (p.path || h.image_id) + " \u00b7 score " + h.score.toFixed(3) + " \u00b7 " + h.n_points + " points"));
      fig.dataset.imageId = h.image_id;
      fig.addEventListener("click", function () { S.highlight = h; goTo(h.image_id); });
      grid.appendChild(fig);
    });
  }

  // drawing a box on the photo in view (file pixels of that photo)
  var drag = null;
  function photoPx(ev) {
    var b = canvas.getBoundingClientRect(), pr = photoRect(S.row);
    var X = (ev.clientX - b.left) * CW / b.width, Y = (ev.clientY - b.top) * CH / b.height;
    return [(X - pr[0]) / pr[2], (Y - pr[1]) / pr[2]];
  }
  canvas.addEventListener("mousedown", function (ev) { if (S.row !== null && !S.busy) { drag = photoPx(ev); ev.preventDefault(); } });
  canvas.addEventListener("mousemove", function (ev) {
    if (!drag) return;
    var q = photoPx(ev);
    S.drawn = {image_id: cams.image_id[S.row], box: [Math.min(drag[0], q[0]), Math.min(drag[1], q[1]), Math.max(drag[0], q[0]), Math.max(drag[1], q[1])]};
    render();
  });
  window.addEventListener("mouseup", function (ev) {
    if (!drag) return;
    var q = photoPx(ev), id = cams.image_id[S.row], r = S.row, a = drag;
    drag = null;
    var box = [Math.max(0, Math.min(a[0], q[0])), Math.max(0, Math.min(a[1], q[1])),
               Math.min(cams.width[r], Math.max(a[0], q[0])), Math.min(cams.height[r], Math.max(a[1], q[1]))];
    if (box[2] - box[0] < 4 || box[3] - box[1] < 4) { S.drawn = null; render(); return; }
    box = box.map(function (v) { return Math.round(v * 100) / 100; });
    S.drawn = {image_id: id, box: box}; S.highlight = null; render();
    status.textContent = "finding the photos of the box\u2026";
    photosOf(id, box).then(function (hits) {
      status.textContent = "box " + box.map(function (v) { return Math.round(v); }).join(",") + " on " + photoPath(id);
      showPhotosOf(id, box, hits);
    }, function (err) { status.textContent = String(err.message || err); });
  });
  canvas.tabIndex = 0;
  canvas.addEventListener("keydown", function (ev) {
    var k = {ArrowLeft: "left", ArrowRight: "right", ArrowUp: "up", ArrowDown: "down", "+": "closer", "-": "wider"}[ev.key];
    if (k) { step(k); ev.preventDefault(); }
  });

  window.placemineViewer = {
    viewFrom: viewFrom, goTo: goTo, step: step, pathTo: pathTo, play: play, photosOf: photosOf, dijkstra: dijkstra,
    related: related,
    state: function () {
      var v = S.view;
      return {image_id: S.row === null ? null : cams.image_id[S.row], busy: S.busy, played: S.played.slice(),
              drawn: S.drawn, highlight: S.highlight, overview_camera: S.plotly || null,
              frames: S.frames, canvas: [CW, CH],
              camera: v ? {centre: v.c.slice(), rotation: matFromQuat(v.q), focal_px: v.f, principal_px: [v.px, v.py],
                           fov_deg: [2 * Math.atan(CW / 2 / v.f) * 180 / Math.PI, 2 * Math.atan(CH / 2 / v.f) * 180 / Math.PI]} : null,
              shown: S.layers.map(function (L) {
                var im = images[String(cams.image_id[L.row])];
                return {image_id: cams.image_id[L.row], alpha: L.alpha, src: im ? im.getAttribute("src") : null,
                        loaded: ready(im), rect: L.exact ? photoRect(L.row) : null};
              })};
    }
  };
  var start = data.initial_camera !== undefined && rowOf[String(data.initial_camera)] !== undefined ? data.initial_camera : cams.image_id[0];
  if (start !== undefined) {
    // at load only the canvas: the 3D figure is still being drawn (explorer.js selects the
    // initial camera when it is), and moving plotly's camera now would draw the scene twice
    S.played.push(Number(start));
    rest(rowOf[String(start)]);
    var im0 = photoImage(start);
    var fin = function () { window.placemineViewerReady = true; };
    if (ready(im0) || !(data.photos[String(start)] || {}).thumb) fin(); else { im0.addEventListener("load", fin); im0.addEventListener("error", fin); }
  } else {
    window.placemineViewerReady = true;
  }
})();
