// The pilot's page: draws each snapshot the companion sends (server-sent events on `events`)
// over the overhead map. It keeps no state of its own beyond the layers it redraws, so a
// reload shows the same. Coordinates: Leaflet's simple CRS with lat = north and lng = east,
// metres in the map frame (what the tiles at `map/tiles` are drawn in).
"use strict";

const map = L.map("map", { crs: L.CRS.Simple, minZoom: -5, maxZoom: 4, zoomSnap: 0.5, attributionControl: false });
map.setView([0, 0], 0);
const renderer = L.canvas({ padding: 0.2 });
const layers = {
  points: L.layerGroup().addTo(map),
  keyframes: L.polyline([], { color: "#ffffff", weight: 1, opacity: 0.7, dashArray: "4 4" }).addTo(map),
  track: L.polyline([], { color: "#3da5ff", weight: 2, className: "track" }).addTo(map),
  fan: L.polygon([], { color: "#ffe066", weight: 1, fillOpacity: 0.12 }).addTo(map),
  oi: L.layerGroup().addTo(map),
  hypotheses: L.layerGroup().addTo(map),
  vehicle: L.layerGroup().addTo(map),
};
let framed = false;

fetch("map.json")
  .then((r) => r.json())
  .then((info) => {
    if (!info.bounds) return;
    const bounds = L.latLngBounds(info.bounds);
    L.tileLayer("map/tiles/{z}/{x}/{y}", {
      bounds,
      minZoom: info.min_zoom,
      maxZoom: info.max_zoom,
      minNativeZoom: info.min_zoom,
      maxNativeZoom: info.max_zoom,
      noWrap: true,
      tileSize: 256,
    }).addTo(map).bringToBack();
    map.fitBounds(bounds);
    framed = true;
  });

function draw(view) {
  layers.track.setLatLngs(view.track);
  layers.keyframes.setLatLngs(view.keyframes);
  layers.fan.setLatLngs(view.fan);
  layers.points.clearLayers();
  for (const p of view.map_points) {
    L.circleMarker(p, { renderer, radius: 1.5, stroke: false, fillColor: "#ff9d2e", fillOpacity: 0.9 }).addTo(layers.points);
  }
  layers.oi.clearLayers();
  for (const f of view.oi_factors) {
    L.circleMarker(f.at, {
      renderer,
      radius: 4,
      color: f.accepted ? "#33d17a" : "#ff5555",
      weight: 2,
      fillOpacity: 0.3,
    }).bindTooltip(`keyframe ${f.key}: ${f.accepted ? "in the graph" : "left out"}`).addTo(layers.oi);
  }
  layers.hypotheses.clearLayers();
  const loc = view.localisation;
  if (loc) {
    loc.hypotheses.forEach((h, i) => {
      L.circleMarker(h.at, { renderer, radius: 9 - Math.min(i, 4), color: "#ffd43b", weight: 2, fill: false })
        .bindTooltip(`hypothesis ${i + 1}: score ${h.score.toFixed(2)}, heading ${h.heading_deg.toFixed(0)} deg`)
        .addTo(layers.hypotheses);
    });
    for (const a of loc.accepted) {
      L.circleMarker(a.at, { renderer, radius: 7, color: "#33d17a", weight: 3, fillOpacity: 0.5 })
        .bindTooltip(`accepted: score ${a.score.toFixed(2)}, heading ${a.heading_deg.toFixed(0)} deg`)
        .addTo(layers.hypotheses);
    }
  }
  layers.vehicle.clearLayers();
  if (view.vehicle) {
    const [n, e, heading] = view.vehicle;
    const h = (heading * Math.PI) / 180;
    L.circleMarker([n, e], { renderer, radius: 5, color: "#ffffff", weight: 2, fillColor: "#3da5ff", fillOpacity: 1 }).addTo(layers.vehicle);
    L.polyline([[n, e], [n + 3 * Math.cos(h), e + 3 * Math.sin(h)]], { color: "#ffffff", weight: 2 }).addTo(layers.vehicle);
    if (!framed) {
      map.setView([n, e], 2);
      framed = true;
    }
  }
  status(view);
}

function row(name, value, cls) {
  const tr = document.createElement("tr");
  const a = document.createElement("td");
  const b = document.createElement("td");
  a.textContent = name;
  b.textContent = value;
  if (cls) b.className = cls;
  tr.append(a, b);
  return tr;
}

function status(view) {
  const s = view.status;
  document.getElementById("clock").textContent = `t ${view.t_s.toFixed(1)} s`;
  const sonar = s.sonar;
  const temperature = ["ok", "hot: reduced rate", "over max: stopped"][sonar.temperature_state] || "?";
  const rows = [
    row("autopilot", s.autopilot ? "heard" : "not heard", s.autopilot ? "ok" : "bad"),
    ...(view.localisation
      ? [
          row(
            "localisation",
            view.localisation.state === "localising"
              ? `localising, ${view.localisation.hypotheses.length} hypotheses`
              : view.localisation.state,
            { localised: "ok", localising: "warn", lost: "bad" }[view.localisation.state],
          ),
        ]
      : []),
    row("estimates", `${s.estimates_sent} sent, ${s.estimate_rate_hz.toFixed(1)} Hz`, s.estimate_rate_hz > 4 ? "ok" : "warn"),
    row("resets", String(s.resets)),
    row(
      "EKF position",
      s.ekf ? `${s.ekf.horizontal_position ? "absolute" : "none"} (variance ${s.ekf.position_variance.toFixed(2)})` : "no EKF report",
      s.ekf ? (s.ekf.horizontal_position ? "ok" : "bad") : "warn",
    ),
    row(
      "sonar",
      sonar.pinging ? `pinging ${sonar.ping_rate_hz ? sonar.ping_rate_hz.toFixed(1) + " Hz" : ""}` : "silent",
      sonar.pinging ? "ok" : "bad",
    ),
    row("sonar temperature", temperature, sonar.temperature_state === 0 ? "ok" : "bad"),
    row("sonar transmit", sonar.transmit_failure ? "failure" : "ok", sonar.transmit_failure ? "bad" : "ok"),
    row("DVL", s.dvl, s.dvl === "ok" ? "ok" : "bad"),
    row("keyframes", String(s.keyframes)),
    row("OI registrations", `${s.oi_registered} registered, ${s.oi_rejected} rejected`),
    row("OI factors in graph", String(s.oi_accepted), s.oi_accepted > 0 ? "ok" : ""),
  ];
  document.getElementById("status").replaceChildren(...rows);
  const notices = view.notices.map((text) => {
    const li = document.createElement("li");
    li.textContent = text;
    return li;
  });
  document.getElementById("notices").replaceChildren(...notices);
}

// The coarse start: a click on the map fills the point; the companion checks the token.
map.on("click", (e) => {
  document.getElementById("start-north").value = e.latlng.lat.toFixed(1);
  document.getElementById("start-east").value = e.latlng.lng.toFixed(1);
});
document.getElementById("start").addEventListener("submit", async (e) => {
  e.preventDefault();
  const value = (id) => document.getElementById(id).value;
  const body = { north_m: Number(value("start-north")), east_m: Number(value("start-east")), radius_m: Number(value("start-radius")) };
  if (value("start-heading") !== "") body.heading_deg = Number(value("start-heading"));
  const answer = document.getElementById("start-answer");
  try {
    const r = await fetch("localisation/start", {
      method: "POST",
      headers: { "Content-Type": "application/json", Authorization: `Bearer ${value("start-token")}` },
      body: JSON.stringify(body),
    });
    answer.textContent = (await r.text()).trim();
    answer.className = r.ok ? "ok" : "bad";
  } catch (err) {
    answer.textContent = `not sent: ${err}`;
    answer.className = "bad";
  }
});

const events = new EventSource("events");
events.addEventListener("view", (e) => {
  document.getElementById("connection").textContent = "";
  draw(JSON.parse(e.data));
});
events.onerror = () => {
  document.getElementById("connection").textContent = "connection lost: retrying";
};
