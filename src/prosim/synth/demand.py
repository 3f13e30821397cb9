"""Traffic demand for a synthesised network: vehicle types with driver variety, routes, parked cars.

* ``vehicles``: a vTypeDistribution of cars, trucks, buses and motorcycles; every type draws its own
  speed factor distribution, imperfection ``sigma``, reaction time ``tau``, acceleration, gaps and
  lane-change eagerness. In sublane simulations (``--lateral-resolution``) the types use SL2015;
  otherwise LC2013 with a finite lane-change duration (set on the ``sumo`` command line) so lane
  changes are gradual, never 3.5 m jumps.
* ``bikes`` and ``peds``: cyclists and pedestrians with varied speeds.
* Routes come from SUMO's ``randomTrips.py --validate`` (unroutable trips would block roads), except
  on merge networks, where fixed mainline / ramp / opposite flows keep the ramp's share realistic.
* Parked cars stand on the kerbside parking lanes for the whole simulation.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prosim.synth.networks import PARKING_VCLASS, Network
from prosim.synth.sumo_env import run_program, tool

#: (vClass, guiShape, length range m, width m, height m, accel, decel, max speed m/s, share)
_VEHICLE_CLASSES = {
    "car": ("passenger", (3.9, 5.0), (1.7, 1.95), 1.5, (2.2, 3.2), (4.0, 5.0), 50.0, 0.78),
    "truck": ("truck", (7.0, 12.0), (2.3, 2.55), 3.4, (1.0, 1.6), (3.5, 4.5), 30.0, 0.08),
    "bus": ("bus", (10.5, 12.5), (2.5, 2.55), 3.2, (1.0, 1.5), (3.5, 4.5), 25.0, 0.05),
    "moto": ("motorcycle", (1.9, 2.3), (0.75, 0.9), 1.4, (3.0, 4.5), (5.0, 7.0), 45.0, 0.09),
}


@dataclass(frozen=True)
class Demand:
    """Files for the ``sumo`` run. route_files: ``.rou.xml`` files; additional: the vType file."""

    route_files: tuple[Path, ...]
    additional: Path
    sublane: bool


def _vtypes(rng: np.random.Generator, sublane: bool) -> str:
    out = ["<additional>", '<vTypeDistribution id="vehicles">']
    for name, (vclass, lens, widths, height, acc, dec, vmax, share) in _VEHICLE_CLASSES.items():
        n_types = 4 if name == "car" else 2
        for k in range(n_types):
            speed_mean = float(rng.uniform(0.9, 1.15))
            attrs = {
                "id": f"{name}{k}",
                "vClass": vclass,
                "probability": f"{share / n_types:.4f}",
                "length": f"{rng.uniform(*lens):.2f}",
                "width": f"{rng.uniform(*widths):.2f}",
                "height": f"{height:.2f}",
                "accel": f"{rng.uniform(*acc):.2f}",
                "decel": f"{rng.uniform(*dec):.2f}",
                "emergencyDecel": "9.0",
                "maxSpeed": f"{vmax:.1f}",
                "sigma": f"{rng.uniform(0.1, 0.6):.2f}",
                "tau": f"{rng.uniform(0.8, 1.6):.2f}",
                "minGap": f"{rng.uniform(1.8, 3.0):.2f}",
                "speedFactor": f"normc({speed_mean:.3f},{rng.uniform(0.05, 0.12):.3f},0.6,1.35)",
                "lcStrategic": f"{rng.uniform(0.5, 2.0):.2f}",
                "lcCooperative": f"{rng.uniform(0.5, 1.0):.2f}",
                "lcSpeedGain": f"{rng.uniform(0.5, 3.0):.2f}",
                "lcKeepRight": f"{rng.uniform(0.3, 1.5):.2f}",
                "lcAssertive": f"{rng.uniform(1.0, 1.8):.2f}",
                "jmIgnoreFoeProb": "0",
                "impatience": f"{rng.uniform(0.0, 0.5):.2f}",
            }
            if sublane:
                attrs["laneChangeModel"] = "SL2015"
                attrs["latAlignment"] = str(rng.choice(["center", "center", "compact", "arbitrary"]))
                attrs["maxSpeedLat"] = f"{rng.uniform(0.6, 1.2):.2f}"
                attrs["lcSublane"] = f"{rng.uniform(0.5, 2.0):.2f}"
                attrs["minGapLat"] = f"{rng.uniform(0.5, 0.8):.2f}"
            else:
                attrs["laneChangeModel"] = "LC2013"
            out.append("<vType " + " ".join(f'{k}="{v}"' for k, v in attrs.items()) + "/>")
    out.append("</vTypeDistribution>")
    out.append('<vTypeDistribution id="bikes">')
    for k in range(3):
        out.append(
            f'<vType id="bike{k}" vClass="bicycle" length="{rng.uniform(1.6, 1.9):.2f}" '
            f'width="{rng.uniform(0.6, 0.7):.2f}" height="1.7" maxSpeed="{rng.uniform(5.0, 8.0):.2f}" '
            f'sigma="{rng.uniform(0.2, 0.5):.2f}" speedFactor="normc(1,0.1,0.6,1.4)" minGap="1.0"'
            + (' laneChangeModel="SL2015" latAlignment="right"' if sublane else "")
            + "/>"
        )
    out.append("</vTypeDistribution>")
    out.append('<vTypeDistribution id="peds">')
    for k in range(3):
        out.append(
            f'<vType id="ped{k}" vClass="pedestrian" length="{rng.uniform(0.25, 0.4):.2f}" '
            f'width="{rng.uniform(0.45, 0.6):.2f}" height="{rng.uniform(1.55, 1.9):.2f}" '
            f'maxSpeed="{rng.uniform(1.1, 1.6):.2f}" speedFactor="normc(1,0.12,0.6,1.5)"/>'
        )
    out.append("</vTypeDistribution>")
    for k in range(3):
        out.append(
            f'<vType id="parked{k}" vClass="{PARKING_VCLASS}" length="{rng.uniform(3.9, 5.0):.2f}" '
            f'width="{rng.uniform(1.7, 1.95):.2f}" height="1.5" minGap="0.5"/>'
        )
    out.append("</additional>")
    return "\n".join(out) + "\n"


def _random_trips(
    work: Path,
    net: Network,
    name: str,
    seed: int,
    end: float,
    density: float,
    trip_attrs: str,
    extra: list[str],
) -> Path:
    route = work / f"{name}.rou.xml"
    run_program(
        [
            tool("randomTrips.py"),
            "-n",
            net.net_file.name,
            "-o",
            f"{name}.trips.xml",
            "-r",
            route.name,
            "--seed",
            str(seed % (2**31)),
            "--validate",
            "--begin",
            "0",
            "--end",
            f"{end:.0f}",
            "--insertion-density",
            f"{density:.2f}",
            "--prefix",
            f"{name}_",
            "--trip-attributes",
            trip_attrs,
            "--additional-files",
            "vtypes.add.xml",
            "--min-distance",
            "100",
            "--fringe-factor",
            "8",
            "--remove-loops",
            *extra,
        ],
        work,
        f"randomTrips ({name})",
    )
    # duarouter copies the vTypes it used into the routes; they are loaded once, from vtypes.add.xml
    tree = ET.parse(route)
    root = tree.getroot()
    for child in list(root):
        if child.tag in ("vType", "vTypeDistribution"):
            root.remove(child)
    tree.write(route, encoding="UTF-8", xml_declaration=True)
    return route


def _parked(work: Path, net: Network, rng: np.random.Generator) -> Path | None:
    if not net.parking_edges:
        return None
    root = ET.parse(net.net_file).getroot()
    cars = []
    for e in root.iter("edge"):
        if e.get("id") not in net.parking_edges:
            continue
        for ln in e.iter("lane"):
            if ln.get("allow") != PARKING_VCLASS:
                continue
            length = float(ln.get("length", "0"))
            pos = float(rng.uniform(10.0, max(10.5, length / 2)))
            stop = min(length - 15.0, pos + float(rng.uniform(40.0, 120.0)))
            k = 0
            while pos < stop:
                vtype = int(rng.integers(0, 3))
                if rng.random() < 0.45:
                    cars.append(
                        (
                            f"parked_{e.get('id')}_{k}",
                            vtype,
                            e.get("id"),
                            ln.get("index"),
                            ln.get("id"),
                            pos + 5.0,
                        )
                    )
                    k += 1
                pos += float(rng.uniform(6.0, 8.5))
    if not cars:
        return None
    lines = ["<routes>"]
    for vid, vt, eid, idx, lid, pos in cars:
        lines.append(
            f'<vehicle id="{vid}" type="parked{vt}" depart="0" departLane="{idx}" departPos="{pos:.2f}" '
            f'departSpeed="0"><route edges="{eid}"/>'
            f'<stop lane="{lid}" endPos="{pos:.2f}" duration="100000"/></vehicle>'
        )
    lines.append("</routes>")
    path = work / "parked.rou.xml"
    path.write_text("\n".join(lines) + "\n")
    return path


def build_demand(net: Network, rng: np.random.Generator, work: Path, seed: int, end: float) -> Demand:
    """Write the vType file and route files for ``net`` in ``work``; ``end`` seconds of demand."""
    sublane = bool(rng.random() < 0.5)
    (work / "vtypes.add.xml").write_text(_vtypes(rng, sublane))
    routes: list[Path] = []
    depart = 'departLane="best" departSpeed="max"'
    if net.flows:
        lines = ["<routes>"]
        for k, f in enumerate(net.flows):
            lines.append(f'<route id="r{k}" edges="{" ".join(f.route)}"/>')
        for k, f in enumerate(net.flows):
            lines.append(
                f'<flow id="flow{k}" type="{f.type_dist}" route="r{k}" begin="0" end="{end:.0f}" '
                f'period="exp({f.rate / 3600.0:.5f})" {depart}/>'
            )
        lines.append("</routes>")
        path = work / "flows.rou.xml"
        path.write_text("\n".join(lines) + "\n")
        routes.append(path)
    else:
        routes.append(
            _random_trips(
                work,
                net,
                "veh",
                seed,
                end,
                float(rng.uniform(150.0, 350.0)),
                f'type="vehicles" {depart}',
                ["--edge-permission", "passenger"],
            )
        )
    if net.bicycles:
        routes.append(
            _random_trips(
                work,
                net,
                "bike",
                seed + 1,
                end,
                float(rng.uniform(15.0, 40.0)),
                'type="bikes" departLane="best"',
                ["--edge-permission", "bicycle"],
            )
        )
    if net.pedestrians:
        routes.append(
            _random_trips(
                work,
                net,
                "ped",
                seed + 2,
                end,
                float(rng.uniform(60.0, 160.0)),
                'type="peds"',
                ["--pedestrians"],
            )
        )
    parked = _parked(work, net, rng)
    if parked is not None:
        routes.append(parked)
    return Demand(tuple(routes), work / "vtypes.add.xml", sublane)
