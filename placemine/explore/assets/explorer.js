// placemine explorer: draws the page's figures and wires clicks. Reads the JSON data block
// written by placemine/explore/pages.py; text that came from files is only ever set through
// textContent or attributes, never as HTML.
(function () {
  "use strict";
  var data = JSON.parse(document.getElementById("pm-data").textContent);
  var config = {responsive: true, displaylogo: false, topojsonURL: "assets/", scrollZoom: true};
  window.placemineReady = false;

  function el(tag, cls, text) {
    var e = document.createElement(tag);
    if (cls) e.className = cls;
    if (text !== undefined && text !== null) e.textContent = String(text);
    return e;
  }

  // "1 inlier", "2 inliers": counts agree with their noun, as placemine/wording.py writes them
  function count(n, noun) { return n + " " + (n === 1 ? noun : noun + "s"); }

  function thumb(imageId) {
    var p = data.photos[String(imageId)];
    var fig = el("figure", "thumb");
    if (p && p.thumb) {
      var img = el("img");
      img.src = "thumbs/" + p.thumb;
      img.alt = p.path;
      img.loading = "lazy";
      fig.appendChild(img);
    } else {
      fig.appendChild(el("div", "missing", "photo not found"));
    }
    fig.appendChild(el("figcaption", null, p ? p.path : "photo not in the database"));
    return fig;
  }

  function showCamera(imageId) {
    var panel = document.getElementById("camera-panel");
    if (!panel) return;
    var p = data.photos[String(imageId)];
    panel.replaceChildren();
    // a photo is named by its file, as everywhere a person reads (the database id is internal)
    panel.appendChild(el("h3", null, p ? p.path : "photo not in the database"));
    var big = thumb(imageId);
    big.classList.add("selected");
    panel.appendChild(big);
    if (p) {
      var dl = el("dl");
      [["path", p.path], ["camera", p.camera], ["taken", p.taken_at], ["GPS", p.gps],
       ["status", p.status]].forEach(function (kv) {
        if (kv[1]) { dl.appendChild(el("dt", null, kv[0])); dl.appendChild(el("dd", null, kv[1])); }
      });
      panel.appendChild(dl);
    }
    var pv = window.placemineViewer;
    if (pv && data.viewer && data.viewer.cams.image_id.indexOf(Number(imageId)) >= 0) {
      var go = el("button", "pv-view-from", "view from this photo");
      go.type = "button";
      go.addEventListener("click", function () {
        pv.goTo(Number(imageId));
        document.getElementById("photoview").scrollIntoView({block: "start"});
      });
      panel.appendChild(go);
    }
    var nb = (data.neighbours || {})[String(imageId)] || [];
    panel.appendChild(el("h4", null, nb.length ? ("match-graph neighbours (" + nb.length + ")") :
                                                  "no verified neighbours"));
    var grid = el("div", "grid small");
    nb.forEach(function (pair) {
      var f = thumb(pair[0]);
      f.appendChild(el("span", "inliers", count(pair[1], "inlier")));
      f.dataset.imageId = pair[0];
      f.addEventListener("click", function () { showCamera(pair[0]); });
      grid.appendChild(f);
    });
    panel.appendChild(grid);
    document.querySelectorAll("#photos figure").forEach(function (f) {
      f.classList.toggle("selected", f.dataset.imageId === String(imageId));
    });
    var gd = document.getElementById("model3d");
    if (gd && gd.data) {
      var idx = gd.data.findIndex(function (t) { return t.name === "cameras"; });
      if (idx >= 0) {
        var ids = gd.data[idx].customdata;
        var colours = [], sizes = [];
        for (var i = 0; i < ids.length; i++) {
          var sel = String(ids[i]) === String(imageId);
          colours.push(sel ? "#ffbf00" : "#d62728");
          sizes.push(sel ? 9 : 4);
        }
        Plotly.restyle(gd, {"marker.color": [colours], "marker.size": [sizes]}, [idx]);
      }
    }
    window.placemineSelected = imageId;
  }
  window.placemineShowCamera = showCamera;

  var plots = [];
  Object.keys(data.figures || {}).forEach(function (id) {
    var div = document.getElementById(id);
    if (!div) return;
    var fig = data.figures[id];
    plots.push(Plotly.newPlot(div, fig.data, fig.layout, config).then(function (gd) {
      gd.on("plotly_click", function (ev) {
        if (!ev || !ev.points || !ev.points.length) return;
        var pt = ev.points[0];
        if (pt.customdata === undefined || pt.customdata === null) return;
        if (id === "map" && typeof pt.customdata === "string") {
          window.location.href = pt.customdata;  // a model's page (a generated file name)
        } else if (id === "model3d") {
          showCamera(pt.customdata);
        }
      });
      return gd;
    }));
  });
  document.querySelectorAll("#photos figure[data-image-id]").forEach(function (f) {
    f.addEventListener("click", function () { showCamera(f.dataset.imageId); });
  });
  // time-lapses: each plays its frames on its time axis (a marker per frame at its date)
  function player(tl) {
    var box = document.getElementById(tl.id);
    if (!box) return;
    var img = box.querySelector("img.tl-frame"), slider = box.querySelector(".tl-slider");
    var label = box.querySelector(".tl-label"), button = box.querySelector(".tl-play");
    var cache = tl.frames.map(function (f) {
      if (!f.src) return null;
      var im = new Image();
      im.src = f.src;
      return im;
    });
    var k = 0, timer = null;
    function show(i) {
      k = (i + tl.frames.length) % tl.frames.length;
      var f = tl.frames[k];
      if (f.src) img.src = f.src; else img.removeAttribute("src");
      img.alt = f.photo;
      slider.value = String(k);
      label.textContent = "frame " + (k + 1) + " of " + tl.frames.length + " · " + f.taken + " · " + f.photo +
        " · " + f.warp + ", residual " + f.residual_px + " px";
      box.dataset.frame = String(k);
      var gd = document.getElementById(tl.axis);
      if (gd && gd.data) Plotly.restyle(gd, {x: [[gd.data[0].x[k]]], y: [[gd.data[0].y[k]]]}, [1]);
    }
    function stop() { if (timer) { clearInterval(timer); timer = null; } button.textContent = "play"; }
    button.addEventListener("click", function () {
      if (timer) { stop(); return; }
      button.textContent = "pause";
      timer = setInterval(function () { show(k + 1); }, Math.max(20, 1000 / (tl.fps || 4)));
    });
    slider.addEventListener("input", function () { stop(); show(parseInt(slider.value, 10)); });
    var gd = document.getElementById(tl.axis);
    if (gd && gd.on) gd.on("plotly_click", function (ev) {
      if (ev && ev.points && ev.points.length && ev.points[0].curveNumber === 0) { stop(); show(ev.points[0].pointIndex); }
    });
    show(0);
    return cache;
  }

  Promise.all(plots).then(function () {
    (data.timelapses || []).forEach(player);
    if (data.initial_camera !== undefined && data.initial_camera !== null) showCamera(data.initial_camera);
    window.placemineReady = true;
  }, function (err) {
    console.error("placemine: a figure failed to draw: " + err);
  });
})();
