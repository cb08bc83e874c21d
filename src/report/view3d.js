// glint's relightable view (issue 17), embedded in report.html: no library, no request.
// Left: the designed tile (or a 3x3 repeat) in WebGL, each facet a plane with its own
// normal, shaded by the base lobe: a Gaussian in the angle between the facet normal and the
// half vector, exp(-theta_h^2 / 2 sigma^2), sigma = the material's lobe width (paper §4),
// plus a dim diffuse term so the unlit facets still show the relief. Right: a far camera's
// view of a large tiled panel: facets are far below a pixel, so a pixel's brightness is the
// tile's facet-slope histogram blurred by the same lobe, read at the slope of the half
// vector of that pixel's view direction and the light (no shadowing, masking or Fresnel).
(function () {
  "use strict";
  var D = JSON.parse(document.getElementById("glint-view-data").textContent);
  function f32(b) {
    var s = atob(b), u = new Uint8Array(s.length);
    for (var i = 0; i < s.length; i++) u[i] = s.charCodeAt(i);
    return new Float32Array(u.buffer);
  }
  var W = D.w, H = D.h, S = D.s, Z = f32(D.z), P = f32(D.p), Q = f32(D.q);
  var SIG = D.sigma_deg * Math.PI / 180;
  var $ = function (id) { return document.getElementById(id); };
  var cv = $("glint-gl"), far = $("glint-far"), pad = $("glint-light");
  var fc = far.getContext("2d", { willReadFrequently: true });
  var st = { yaw: -0.6, pitch: 0.9, dist: 2.4, light: [0.25, 0.15], rep: 1, k: 1 };
  var gl = cv.getContext("webgl", { preserveDrawingBuffer: true, antialias: true });
  if (!gl) { $("glint-view-msg").textContent = "This browser has no WebGL: the 3D view is off."; return; }

  function plane(i, x, y) {
    return Z[i] + P[i] * (x - (i % W + 0.5) * S) + Q[i] * (y - (Math.floor(i / W) + 0.5) * S);
  }
  var zMean = 0;
  for (var i = 0; i < Z.length; i++) zMean += Z[i] / Z.length;
  // Triangles (position, normal) of R×R tiles: facet planes and the walls between them.
  function mesh(R) {
    var v = [], c = R * W * S / 2, d = R * H * S / 2;
    function quad(a, b, e, f, n) {
      [a, b, e, a, e, f].forEach(function (p) { v.push(p[0] - c, p[1] - d, p[2] - zMean, n[0], n[1], n[2]); });
    }
    for (var ty = 0; ty < R; ty++) for (var tx = 0; tx < R; tx++) for (var i = 0; i < W * H; i++) {
      var fx = i % W, fy = Math.floor(i / W), ox = tx * W * S, oy = ty * H * S;
      var x0 = fx * S, x1 = x0 + S, y0 = fy * S, y1 = y0 + S;
      var l = Math.hypot(P[i], Q[i], 1), n = [-P[i] / l, -Q[i] / l, 1 / l];
      var p = function (x, y, z) { return [x + ox, y + oy, z]; };
      quad(p(x0, y0, plane(i, x0, y0)), p(x1, y0, plane(i, x1, y0)), p(x1, y1, plane(i, x1, y1)), p(x0, y1, plane(i, x0, y1)), n);
      if (fx + 1 < W || tx + 1 < R) {
        var j = fy * W + (fx + 1) % W, bx = fx + 1 < W ? x1 : 0;
        var a0 = plane(i, x1, y0), a1 = plane(i, x1, y1), b0 = plane(j, bx, y0), b1 = plane(j, bx, y1);
        quad(p(x1, y0, a0), p(x1, y1, a1), p(x1, y1, b1), p(x1, y0, b0), [a0 + a1 > b0 + b1 ? 1 : -1, 0, 0]);
      }
      if (fy + 1 < H || ty + 1 < R) {
        var k = ((fy + 1) % H) * W + fx, by = fy + 1 < H ? y1 : 0;
        var c0 = plane(i, x0, y1), c1 = plane(i, x1, y1), e0 = plane(k, x0, by), e1 = plane(k, x1, by);
        quad(p(x0, y1, c0), p(x1, y1, c1), p(x1, y1, e1), p(x0, y1, e0), [0, c0 + c1 > e0 + e1 ? 1 : -1, 0]);
      }
    }
    return new Float32Array(v);
  }

  function shader(type, src) {
    var s = gl.createShader(type);
    gl.shaderSource(s, src); gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) console.error("glint view: " + gl.getShaderInfoLog(s));
    return s;
  }
  var prog = gl.createProgram();
  gl.attachShader(prog, shader(gl.VERTEX_SHADER,
    "attribute vec3 aP;attribute vec3 aN;uniform mat4 uM;varying vec3 vP;varying vec3 vN;" +
    "void main(){vP=aP;vN=aN;gl_Position=uM*vec4(aP,1.0);}"));
  gl.attachShader(prog, shader(gl.FRAGMENT_SHADER,
    "precision highp float;varying vec3 vP;varying vec3 vN;uniform vec3 uE;uniform vec3 uL;uniform float uS;" +
    "void main(){vec3 n=normalize(vN),v=normalize(uE-vP);if(dot(n,v)<0.0)n=-n;vec3 h=normalize(uL+v);" +
    "float t=acos(clamp(dot(n,h),-1.0,1.0));float s=exp(-t*t/(2.0*uS*uS));" +
    "vec3 c=vec3(0.13,0.14,0.16)*(0.3+0.7*max(dot(n,uL),0.0))+vec3(1.0,0.96,0.88)*s;" +
    "gl_FragColor=vec4(pow(min(c,vec3(1.0)),vec3(0.4545)),1.0);}"));
  gl.linkProgram(prog);
  if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) console.error("glint view: " + gl.getProgramInfoLog(prog));
  gl.useProgram(prog);
  var buf = gl.createBuffer(), count = 0, loc = function (n) { return gl.getUniformLocation(prog, n); };
  function upload() {
    var m = mesh(st.rep);
    gl.bindBuffer(gl.ARRAY_BUFFER, buf);
    gl.bufferData(gl.ARRAY_BUFFER, m, gl.STATIC_DRAW);
    count = m.length / 6;
    [["aP", 0], ["aN", 12]].forEach(function (a) {
      var l = gl.getAttribLocation(prog, a[0]);
      gl.enableVertexAttribArray(l);
      gl.vertexAttribPointer(l, 3, gl.FLOAT, false, 24, a[1]);
    });
  }
  function lightDir() {
    var x = st.light[0], y = st.light[1], r = Math.hypot(x, y);
    if (r > 0.999) { x *= 0.999 / r; y *= 0.999 / r; }
    return [x, y, Math.sqrt(1 - x * x - y * y)];
  }
  // Column-major perspective × look-at (z up), for a camera at `e` looking at the origin.
  function matrix(e, aspect) {
    var r = Math.hypot(e[0], e[1], e[2]), f = 1 / Math.tan(0.35), nr = 0.02 * r, fr = 4 * r;
    var zc = norm(e), xc = norm(cross([0, 0, 1], zc)), yc = cross(zc, xc);
    var V = [xc[0], yc[0], zc[0], 0, xc[1], yc[1], zc[1], 0, xc[2], yc[2], zc[2], 0,
      -dot(xc, e), -dot(yc, e), -dot(zc, e), 1];
    var Pm = [f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (fr + nr) / (nr - fr), -1, 0, 0, 2 * fr * nr / (nr - fr), 0];
    var M = [];
    for (var c = 0; c < 4; c++) for (var r = 0; r < 4; r++) {
      var s = 0;
      for (var k = 0; k < 4; k++) s += Pm[k * 4 + r] * V[c * 4 + k];
      M.push(s);
    }
    return M;
  }
  function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
  function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
  function norm(a) { var l = Math.hypot(a[0], a[1], a[2]); return [a[0] / l, a[1] / l, a[2] / l]; }
  var span = Math.max(W, H) * S;
  function draw3d() {
    var r = st.dist * span * st.rep, cp = Math.cos(st.pitch);
    var e = [r * cp * Math.cos(st.yaw), r * cp * Math.sin(st.yaw), r * Math.sin(st.pitch)];
    gl.viewport(0, 0, cv.width, cv.height);
    gl.clearColor(0.98, 0.98, 0.98, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    gl.uniformMatrix4fv(loc("uM"), false, matrix(e, cv.width / cv.height));
    gl.uniform3fv(loc("uE"), e);
    gl.uniform3fv(loc("uL"), lightDir());
    gl.uniform1f(loc("uS"), SIG * st.k);
    gl.drawArrays(gl.TRIANGLES, 0, count);
  }

  // The far view's lookup table: the facet-slope histogram blurred by the lobe (in slope
  // units the lobe's σ is about σ in radians for the small slopes of a tile).
  var N = 96, ext = 0, hist;
  for (i = 0; i < P.length; i++) ext = Math.max(ext, Math.abs(P[i]), Math.abs(Q[i]));
  function histogram() {
    var e = ext * 1.05 + 3 * SIG * st.k + 1e-3, b = 2 * e / N, sb = Math.max(SIG * st.k / b, 0.5);
    var h = new Float32Array(N * N), t = new Float32Array(N * N), g = [], R = Math.ceil(3 * sb);
    for (var j = -R; j <= R; j++) g.push(Math.exp(-j * j / (2 * sb * sb)));
    for (var i = 0; i < P.length; i++) {
      var u = Math.floor((P[i] + e) / b), v = Math.floor((Q[i] + e) / b);
      h[Math.min(v, N - 1) * N + Math.min(u, N - 1)] += 1;
    }
    for (var pass = 0; pass < 2; pass++) {
      var src = pass ? t : h, dst = pass ? h : t;
      for (var y = 0; y < N; y++) for (var x = 0; x < N; x++) {
        var s = 0;
        for (j = -R; j <= R; j++) {
          var xx = pass ? x : x + j, yy = pass ? y + j : y;
          if (xx >= 0 && xx < N && yy >= 0 && yy < N) s += g[j + R] * src[yy * N + xx];
        }
        dst[y * N + x] = s;
      }
    }
    var m = 0;
    for (i = 0; i < N * N; i++) m = Math.max(m, h[i]);
    hist = { h: h, e: e, b: b, m: m };
  }
  // A camera at height 1 above a panel 2 wide sees view directions out to 45° (55° in the
  // corners); pixel (u, v) sees the panel point (u, v, 0).
  function drawFar() {
    var c = fc, n = far.width, img = c.createImageData(n, n), L = lightDir();
    for (var py = 0; py < n; py++) for (var px = 0; px < n; px++) {
      var u = 2 * (px + 0.5) / n - 1, v = 1 - 2 * (py + 0.5) / n;
      var w = norm([-u, -v, 1]), hx = L[0] + w[0], hy = L[1] + w[1], hz = L[2] + w[2];
      var a = (-hx / hz + hist.e) / hist.b - 0.5, bq = (-hy / hz + hist.e) / hist.b - 0.5;
      var x = Math.floor(a), y = Math.floor(bq), fx = a - x, fy = bq - y, val = 0;
      if (x >= 0 && y >= 0 && x + 1 < N && y + 1 < N) {
        var H0 = hist.h;
        val = (H0[y * N + x] * (1 - fx) + H0[y * N + x + 1] * fx) * (1 - fy) + (H0[y * N + N + x] * (1 - fx) + H0[y * N + N + x + 1] * fx) * fy;
      }
      var g = 255 * Math.pow(Math.min(val / hist.m, 1), 0.4545), o = 4 * (py * n + px);
      img.data[o] = 20 + 0.92 * g; img.data[o + 1] = 22 + 0.9 * g; img.data[o + 2] = 26 + 0.85 * g; img.data[o + 3] = 255;
    }
    c.putImageData(img, 0, 0);
  }
  function drawPad() {
    var c = pad.getContext("2d"), n = pad.width, r = n / 2 - 3, L = st.light;
    c.clearRect(0, 0, n, n);
    c.strokeStyle = "#888"; c.beginPath(); c.arc(n / 2, n / 2, r, 0, 7); c.stroke();
    c.fillStyle = "#f5b400"; c.beginPath(); c.arc(n / 2 + L[0] * r, n / 2 - L[1] * r, 6, 0, 7); c.fill();
  }
  var pending = false;
  function draw() { pending = false; draw3d(); drawFar(); drawPad(); }
  function later() { if (!pending) { pending = true; requestAnimationFrame(draw); } }

  // Orbit (one pointer), pinch (two), wheel zoom on the 3D canvas; the light follows a
  // pointer on the light pad.
  var ptrs = new Map(), pinch = 0;
  cv.addEventListener("pointerdown", function (e) { cv.setPointerCapture(e.pointerId); ptrs.set(e.pointerId, [e.clientX, e.clientY]); pinch = 0; });
  cv.addEventListener("pointermove", function (e) {
    if (!ptrs.has(e.pointerId)) return;
    var o = ptrs.get(e.pointerId);
    ptrs.set(e.pointerId, [e.clientX, e.clientY]);
    if (ptrs.size === 1) {
      st.yaw -= (e.clientX - o[0]) * 0.01;
      st.pitch = Math.min(1.55, Math.max(0.05, st.pitch + (e.clientY - o[1]) * 0.01));
    } else {
      var q = Array.from(ptrs.values()), d = Math.hypot(q[0][0] - q[1][0], q[0][1] - q[1][1]);
      if (pinch) zoom(pinch / d);
      pinch = d;
    }
    later();
  });
  ["pointerup", "pointercancel"].forEach(function (t) { cv.addEventListener(t, function (e) { ptrs.delete(e.pointerId); pinch = 0; }); });
  cv.addEventListener("wheel", function (e) { e.preventDefault(); zoom(Math.exp(e.deltaY * 0.001)); later(); }, { passive: false });
  function zoom(f) { st.dist = Math.min(8, Math.max(0.3, st.dist * f)); }
  function padMove(e) {
    if (e.type !== "pointerdown" && !e.buttons && e.pointerType === "mouse") return;
    var b = pad.getBoundingClientRect(), r = b.width / 2 - 3;
    setLight((e.clientX - b.left - b.width / 2) / r, -(e.clientY - b.top - b.height / 2) / r);
  }
  pad.addEventListener("pointerdown", function (e) { pad.setPointerCapture(e.pointerId); padMove(e); });
  pad.addEventListener("pointermove", padMove);
  function setLight(x, y) {
    var r = Math.hypot(x, y);
    st.light = r > 1 ? [x / r, y / r] : [x, y];
    later();
  }
  $("glint-repeat").addEventListener("change", function (e) { st.rep = e.target.checked ? 3 : 1; upload(); later(); });
  function setLobe(k) { st.k = k; $("glint-lobe-k").textContent = k; histogram(); later(); }
  $("glint-lobe").addEventListener("input", function (e) { setLobe(+e.target.value); });

  // The test hook CI drives: set the light, draw now, and read both views' pixels.
  var last = null;
  window.glintView = {
    setLight: function (x, y) { setLight(x, y); draw(); },
    setLobe: function (k) { $("glint-lobe").value = k; setLobe(k); draw(); },
    setRepeat: function (on) { $("glint-repeat").checked = on; st.rep = on ? 3 : 1; upload(); draw(); },
    stats: function () {
      draw();
      var n = cv.width * cv.height, px = new Uint8Array(4 * n), lit = 0, sum = 0, changed = 0;
      gl.readPixels(0, 0, cv.width, cv.height, gl.RGBA, gl.UNSIGNED_BYTE, px);
      var fpx = fc.getImageData(0, 0, far.width, far.height).data, flit = 0;
      for (var i = 0; i < n; i++) {
        var o = 4 * i, y = px[o] + px[o + 1] + px[o + 2];
        sum += y;
        if (Math.abs(y - 3 * 250) > 6) lit++;
        if (last && Math.abs(y - last.px[o] - last.px[o + 1] - last.px[o + 2]) > 6) changed++;
      }
      var fchanged = 0;
      for (i = 0; i < fpx.length; i += 4) {
        if (fpx[i] > 40) flit++;
        if (last && Math.abs(fpx[i] - last.fpx[i]) > 6) fchanged++;
      }
      var r = { covered: lit / n, mean: sum / (3 * n), changed: last ? changed / n : null,
        farLit: flit / (fpx.length / 4), farChanged: last ? fchanged / (fpx.length / 4) : null };
      last = { px: px, fpx: fpx };
      return r;
    }
  };
  upload(); histogram(); draw();
})();
