// Analysis page: the tables and figures of `tgld analyze` for one study, drawn by the server.
// The browser sends the HTTP Basic login it gave for /admin/analysis with every request below.
(() => {
  "use strict";

  const $ = (id) => document.getElementById(id);
  const ui = {
    form: $("study-form"), select: $("study-select"), noStudies: $("no-studies"), status: $("status"),
    message: $("message"), result: $("result"), summary: $("summary-line"), pairing: $("pairing"),
    notes: $("notes"), figures: $("figures"), tables: $("tables"),
  };
  const FIGURE_TITLES = {
    fig4_safety: "Safety by group (cf. Fig. 4)",
    fig5_efficiency: "Efficiency by group (cf. Fig. 5)",
    fig6_comfort: "Comfort by group (cf. Fig. 6)",
    fig7_ablation: "With vs without trust (cf. Fig. 7)",
    trust_scatter: "Online trust (final p_j) against reported trust",
    trust_trajectories: "Each participant's trust across trials",
    pj_over_time: "p_j over time beside the questionnaire",
  };
  const debug = { loaded: null, lastError: null };
  window.tgldAnalysis = debug;

  async function api(path) {
    const r = await fetch(path, { cache: "no-store", credentials: "same-origin" });
    const body = r.headers.get("content-type")?.includes("json") ? await r.json() : await r.text();
    if (!r.ok) {
      const detail = body && body.detail;
      throw new Error(typeof detail === "string" ? detail : JSON.stringify(detail ?? body));
    }
    return body;
  }

  function el(tag, text, cls) {
    const e = document.createElement(tag);
    if (text !== undefined && text !== null) e.textContent = text;
    if (cls) e.className = cls;
    return e;
  }

  function link(href, text) {
    const a = el("a", text);
    a.href = href;
    a.setAttribute("download", "");
    return a;
  }

  function fmt(v) {
    if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toPrecision(4);
    if (v === null || v === undefined) return "n/a";
    return String(v);
  }

  function base(study) {
    return `/api/admin/analysis/studies/${encodeURIComponent(study)}`;
  }

  function renderTable(name, rows, study) {
    const block = el("div", null, "table-block");
    block.id = `table-${name}`;
    const h = el("h3", name);
    h.appendChild(link(`${base(study)}/tables/${name}.csv`, "CSV"));
    block.appendChild(h);
    if (!rows) {
      block.appendChild(el("p", "Too long to show here: download the CSV."));
      return block;
    }
    if (rows.length === 0) {
      block.appendChild(el("p", "No rows."));
      return block;
    }
    const table = el("table");
    const head = el("tr");
    const cols = Object.keys(rows[0]);
    for (const c of cols) head.appendChild(el("th", c));
    const thead = el("thead");
    thead.appendChild(head);
    table.appendChild(thead);
    const tbody = el("tbody");
    for (const r of rows) {
      const tr = el("tr");
      for (const c of cols) tr.appendChild(el("td", fmt(r[c]), typeof r[c] === "number" ? "num" : ""));
      tbody.appendChild(tr);
    }
    table.appendChild(tbody);
    block.appendChild(table);
    return block;
  }

  function renderFigure(name, study) {
    const fig = el("figure");
    fig.id = `figure-${name}`;
    const img = el("img");
    img.alt = FIGURE_TITLES[name] || name;
    img.src = `${base(study)}/figures/${name}.png`;
    img.loading = "lazy";
    fig.appendChild(img);
    const cap = el("figcaption");
    cap.appendChild(el("strong", FIGURE_TITLES[name] || name));
    for (const f of ["png", "svg", "csv"]) cap.appendChild(link(`${base(study)}/figures/${name}.${f}`, f.toUpperCase()));
    fig.appendChild(cap);
    return fig;
  }

  async function analyse(study) {
    ui.status.textContent = `Analysing ${study} …`;
    ui.message.hidden = true;
    ui.result.hidden = true;
    try {
      const a = await api(base(study));
      debug.loaded = a;
      ui.status.textContent = "";
      if (!a.ok) {
        ui.message.textContent = `This study cannot be analysed yet: ${a.message}`;
        ui.message.hidden = false;
        return;
      }
      ui.summary.textContent = `${a.study}: ${a.n_trials} trials analysed (${a.n_left_out} left out: practice or unfinished).`;
      ui.pairing.textContent = `Wilcoxon signed-rank, two-sided, ${a.pairing}.`;
      ui.notes.replaceChildren(...a.notes.map((n) => el("li", n)));
      ui.figures.replaceChildren(...a.figures.map((f) => renderFigure(f, study)));
      ui.tables.replaceChildren(...a.table_names.map((t) => renderTable(t, a.tables[t], study)));
      ui.result.hidden = false;
    } catch (err) {
      debug.lastError = err.message;
      ui.status.textContent = "";
      ui.message.textContent = `Could not analyse ${study}: ${err.message}`;
      ui.message.hidden = false;
    }
  }

  async function start() {
    try {
      const { studies } = await api("/api/admin/analysis/studies");
      ui.select.replaceChildren(...studies.map((s) => { const o = el("option", s); o.value = s; return o; }));
      ui.noStudies.hidden = studies.length > 0;
      const wanted = new URLSearchParams(location.search).get("study");
      if (wanted !== null) {
        if (!studies.includes(wanted)) {
          const o = el("option", wanted);
          o.value = wanted;
          ui.select.appendChild(o);
        }
        ui.select.value = wanted;
        await analyse(wanted);
      }
      debug.studies = studies;
    } catch (err) {
      debug.lastError = err.message;
      ui.message.textContent = `Could not list the studies: ${err.message}`;
      ui.message.hidden = false;
    }
  }

  ui.form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    if (ui.select.value) {
      history.replaceState(null, "", `?study=${encodeURIComponent(ui.select.value)}`);
      analyse(ui.select.value);
    }
  });
  start();
})();
