// casp serve: live progress (server-sent events), the compare picker, the YAML download.
(function () {
  "use strict";
  function text(el, s) { el.textContent = s; }
  var box = document.getElementById("progress");
  if (box && window.EventSource) {
    var id = box.getAttribute("data-job");
    var list = document.getElementById("progress-lines");
    var fill = document.getElementById("progress-fill");
    var es = new EventSource("/api/jobs/" + encodeURIComponent(id) + "/events");
    var seen = 0;
    es.addEventListener("progress", function (ev) {
      var d = JSON.parse(ev.data);
      seen += 1;
      if (seen > list.children.length) { var li = document.createElement("li"); text(li, d.msg); list.appendChild(li); list.scrollTop = list.scrollHeight; }
      var msg = d.msg || "";
      var m = /^\[(\d+)\/(\d+)\]/.exec(msg);        // the dry run's stages: 0 .. 70 %
      var sm = /^\[sim (\d+)\/(\d+)\]/.exec(msg);   // the simulation's stages: 70 .. 100 %
      var ph = /^(\w+): ([\d.]+) \/ ([\d.]+) s simulated/.exec(msg);  // a phase's simulated time
      if (m) { fill.style.width = Math.round(70 * (+m[1] - 0.5) / +m[2]) + "%"; }
      else if (sm) { fill.style.width = Math.round(70 + 30 * (+sm[1] - 0.5) / +sm[2]) + "%"; }
      if (ph) {
        text(document.getElementById("sim-label"), "simulation, " + ph[1] + ": " + ph[2] + " of " + ph[3] + " s simulated");
        document.getElementById("sim-fill").style.width = Math.min(100, Math.round(100 * +ph[2] / +ph[3])) + "%";
      }
    });
    es.addEventListener("state", function (ev) {
      var d = JSON.parse(ev.data); var st = document.getElementById("job-state"); if (st) { text(st, d.state); st.className = "state s-" + d.state; }
      var title = document.getElementById("progress-title");
      if (title) { text(title, d.state === "queued" ? "Waiting for a free worker" : d.state === "running" ? "Running" : d.state); }
    });
    es.addEventListener("end", function () { es.close(); window.location.reload(); });
  }
  var boxes = document.querySelectorAll("input.cmp");
  if (boxes.length) {
    var btn = document.getElementById("compare-btn");
    var picked = [];
    boxes.forEach(function (b) {
      b.addEventListener("change", function () {
        picked = Array.prototype.filter.call(boxes, function (x) { return x.checked; }).map(function (x) { return x.value; });
        btn.disabled = picked.length !== 2;
        document.getElementById("cmp-a").value = picked[0] || "";
        document.getElementById("cmp-b").value = picked[1] || "";
      });
    });
  }
  var readout = document.getElementById("field-readout");
  if (readout) {
    document.querySelectorAll("svg.field circle.slot, svg.field g").forEach(function (el) {
      el.addEventListener("mouseenter", function () {
        var t = el.querySelector("title"); if (t) { text(readout, t.textContent); }
      });
    });
  }
  // show a criterion's own fields (value and component, or the fracture's), a load's own wrench
  document.addEventListener("change", function (ev) {
    var el = ev.target;
    if (!el.name) { return; }
    if (/-type$/.test(el.name) && el.closest(".crit")) { el.closest(".crit").setAttribute("data-type", el.value); }
    if (/^lp-\d+-kind$/.test(el.name) && el.closest(".load-path")) { el.closest(".load-path").setAttribute("data-kind", el.value); }
    if (el.name === "tr-mode" && el.closest(".two-robot")) { el.closest(".two-robot").setAttribute("data-mode", el.value); }
  });
  document.addEventListener("click", function (ev) {
    var b = ev.target.closest && ev.target.closest("#btn-download");
    if (!b) { return; }
    ev.preventDefault();
    var form = document.getElementById("motion-form");
    fetch(b.getAttribute("data-url"), { method: "POST", body: new FormData(form), credentials: "same-origin" }).then(function (r) {
      if (!r.ok) { return r.json().then(function (j) { alert(j.error); }); }
      var name = (form.elements["name"].value || "motion").replace(/[^A-Za-z0-9_.-]+/g, "_") + ".yaml";
      return r.blob().then(function (blob) {
        var a = document.createElement("a"); a.href = URL.createObjectURL(blob); a.download = name; document.body.appendChild(a); a.click(); a.remove();
      });
    });
  });
})();
