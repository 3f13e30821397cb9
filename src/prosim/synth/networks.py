"""Road-network templates for SUMO scene synthesis, randomised by seed.

Each template draws its geometry, lane counts, speeds, control type and features (sidewalks,
crosswalks, bike lanes, kerbside parking) from a :class:`numpy.random.Generator`, writes SUMO plain
XML (or calls ``netgenerate``) in a private work directory, and runs ``netconvert``. Coordinates are
metres in the SUMO network frame (``--offset.disable-normalization``: the templates' main junction is
at the origin).

Kerbside parking is a real lane (vClass ``custom1``, no through traffic) between the rightmost travel
lane and the sidewalk, so parked cars are SUMO vehicles standing on it and never sit on a bike lane or
sidewalk (SUMO's parkingArea spaces are placed beside the rightmost lane, which with guessed bike
lanes or sidewalks puts them there).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from prosim.synth.sumo_env import binary, run_program

#: vClass of the kerbside parking lanes (and of the parked cars standing on them).
PARKING_VCLASS = "custom1"


class NetworkKind(str, enum.Enum):
    """Network templates. ``--kinds`` takes these values."""

    INTERSECTION = "intersection"  #: signalised 4-way intersection, skewed arms, left-turn pockets
    TJUNCTION = "tjunction"  #: T-junction: stop sign, all-way stop, signal or priority
    MERGE = "merge"  #: multi-lane arterial or highway with an on-ramp and acceleration lane
    GRID = "grid"  #: netgenerate grid
    SPIDER = "spider"  #: netgenerate spider web
    RANDOM = "random"  #: netgenerate random network


@dataclass(frozen=True)
class Flow:
    """A fixed-route flow (used where random trips would load ramps like the mainline).

    Attributes:
        route: edge ids. rate: vehicles per hour. type_dist: vTypeDistribution id.
    """

    route: tuple[str, ...]
    rate: float
    type_dist: str = "vehicles"


@dataclass(frozen=True)
class Network:
    """A converted network and what the demand generator needs to know about it.

    Attributes:
        kind: the template. variant: a short description (e.g. ``"allway_stop"``, ``"highway"``).
        net_file: the ``.net.xml``. freeway: lanes are freeway lanes (WOMD ``TYPE_FREEWAY``).
        centres: ``[K, 2]`` metres, network frame: points of interest (main junctions) the
            recording centres its windows on.
        parking_edges: edges that have a kerbside parking lane.
        flows: fixed-route flows; empty means random trips.
        pedestrians, bicycles: whether the network has sidewalks / bike-usable lanes for that demand.
    """

    kind: NetworkKind
    variant: str
    net_file: Path
    freeway: bool
    centres: np.ndarray
    parking_edges: tuple[str, ...] = ()
    flows: tuple[Flow, ...] = ()
    pedestrians: bool = True
    bicycles: bool = True
    extra: dict[str, float] = field(default_factory=dict)


_COMMON_NETCONVERT = [
    "--no-turnarounds",
    "true",
    "--junctions.corner-detail",
    "6",
    "--junctions.internal-link-detail",
    "8",
    "--offset.disable-normalization",
    "true",
    "--no-warnings",
    "true",
    "--tls.default-type",
    "static",
]


def _features(rng: np.random.Generator, speed: float) -> tuple[list[str], bool, bool]:
    """netconvert options for sidewalks, crosswalks and (half of the time) bike lanes.

    Returns (options, pedestrian demand, bicycle demand); cyclists ride on bike lanes where there
    are some and on the road otherwise, so both demands are always on for these networks.
    """
    opts = [
        "--sidewalks.guess",
        "true",
        "--sidewalks.guess.max-speed",
        "20",
        "--crossings.guess",
        "true",
        "--crossings.guess.speed-threshold",
        "20",
        "--walkingareas",
        "true",
        "--default.sidewalk-width",
        f"{rng.uniform(2.0, 3.0):.2f}",
        "--default.crossing-width",
        f"{rng.uniform(3.0, 4.5):.2f}",
    ]
    bikes = bool(rng.random() < 0.5) and speed < 22.0
    if bikes:
        opts += ["--bikelanes.guess", "true", "--default.bikelane-width", f"{rng.uniform(1.5, 2.0):.2f}"]
    return opts, True, True


class _Plain:
    """Writer for SUMO plain XML (nodes, edges, connections)."""

    def __init__(self) -> None:
        self.nodes: list[str] = []
        self.edges: list[str] = []
        self.cons: list[str] = []

    def node(self, nid: str, x: float, y: float, ntype: str = "priority") -> None:
        self.nodes.append(f'<node id="{nid}" x="{x:.2f}" y="{y:.2f}" type="{ntype}"/>')

    def edge(
        self,
        eid: str,
        src: str,
        dst: str,
        lanes: int,
        speed: float,
        priority: int = 2,
        parking: bool = False,
        lane_width: float = 3.3,
        extra_lanes: tuple[str, ...] = (),
        shape: list[tuple[float, float]] | None = None,
        etype: str = "",
    ) -> None:
        """``lanes`` travel lanes (+1 parking lane at index 0 if ``parking``); ``extra_lanes`` are
        explicit ``allow`` lists placed first (rightmost), e.g. ``("pedestrian",)``."""
        total = lanes + int(parking) + len(extra_lanes)
        attrs = (
            f'id="{eid}" from="{src}" to="{dst}" numLanes="{total}" speed="{speed:.2f}" '
            f'priority="{priority}" width="{lane_width:.2f}"'
        )
        if shape is not None:
            attrs += " shape=" + quoteattr(" ".join(f"{x:.2f},{y:.2f}" for x, y in shape))
        if etype:
            attrs += f' type="{etype}"'
        inner = []
        idx = 0
        for allow in extra_lanes:
            width = 2.5 if allow == "pedestrian" else 1.8
            inner.append(f'<lane index="{idx}" allow="{allow}" width="{width:.2f}"/>')
            idx += 1
        if parking:
            inner.append(f'<lane index="{idx}" allow="{PARKING_VCLASS}" width="2.30" speed="1.0"/>')
            idx += 1
        for k in range(idx, total):
            inner.append(f'<lane index="{k}" disallow="pedestrian {PARKING_VCLASS}"/>')
        self.edges.append(f"<edge {attrs}>" + "".join(inner) + "</edge>")

    def connect(self, src: str, src_lane: int, dst: str, dst_lane: int) -> None:
        self.cons.append(f'<connection from="{src}" to="{dst}" fromLane="{src_lane}" toLane="{dst_lane}"/>')

    def write(self, work: Path, name: str) -> list[str]:
        (work / f"{name}.nod.xml").write_text("<nodes>\n" + "\n".join(self.nodes) + "\n</nodes>\n")
        (work / f"{name}.edg.xml").write_text("<edges>\n" + "\n".join(self.edges) + "\n</edges>\n")
        args = ["--node-files", f"{name}.nod.xml", "--edge-files", f"{name}.edg.xml"]
        if self.cons:
            (work / f"{name}.con.xml").write_text(
                "<connections>\n" + "\n".join(self.cons) + "\n</connections>\n"
            )
            args += ["--connection-files", f"{name}.con.xml"]
        return args


def _polar(angle_deg: float, r: float) -> tuple[float, float]:
    a = math.radians(angle_deg)
    return r * math.cos(a), r * math.sin(a)


def _arms(
    plain: _Plain,
    rng: np.random.Generator,
    angles: list[float],
    lanes: list[int],
    speeds: list[float],
    priorities: list[int],
    pockets: bool,
    parking_p: float,
    lane_width: float,
) -> list[str]:
    """Arms around node ``C`` at the origin; returns the edges that got a parking lane."""
    parking_edges = []
    for k, (ang, n, v, prio) in enumerate(zip(angles, lanes, speeds, priorities)):
        length = float(rng.uniform(170.0, 260.0))
        ox, oy = _polar(ang, length)
        plain.node(f"O{k}", ox, oy)
        park = bool(rng.random() < parking_p)
        if pockets and n >= 1:
            pocket = float(rng.uniform(35.0, 60.0))
            px, py = _polar(ang, pocket)
            plain.node(f"P{k}", px, py)
            plain.edge(f"in{k}a", f"O{k}", f"P{k}", n, v, prio, parking=park, lane_width=lane_width)
            plain.edge(f"in{k}b", f"P{k}", "C", n + 1, v, prio, lane_width=lane_width)
            if park:
                parking_edges.append(f"in{k}a")
        else:
            plain.edge(f"in{k}", f"O{k}", "C", n, v, prio, parking=park, lane_width=lane_width)
            if park:
                parking_edges.append(f"in{k}")
        plain.edge(f"out{k}", "C", f"O{k}", n, v, prio, parking=park, lane_width=lane_width)
        if park:
            parking_edges.append(f"out{k}")
    return parking_edges


def build_network(kind: NetworkKind, rng: np.random.Generator, work: Path, seed: int) -> Network:
    """Draw a network of ``kind`` from ``rng`` and convert it in ``work``; returns the :class:`Network`."""
    work.mkdir(parents=True, exist_ok=True)
    net_file = work / "scene.net.xml"
    lane_width = float(rng.uniform(3.1, 3.7))
    common = _COMMON_NETCONVERT + [
        "--default.lanewidth",
        f"{lane_width:.2f}",
        "--default.junctions.radius",
        f"{rng.uniform(5.0, 9.0):.2f}",
        "--tls.cycle.time",
        str(int(rng.integers(60, 100))),
    ]
    if kind in (NetworkKind.INTERSECTION, NetworkKind.TJUNCTION):
        plain = _Plain()
        speed = float(rng.uniform(11.0, 16.7))
        if kind is NetworkKind.INTERSECTION:
            variant = "traffic_light"
            base = [0.0, 90.0, 180.0, 270.0]
            angles = [b + float(rng.uniform(-20.0, 20.0)) for b in base]
            main, cross = int(rng.integers(1, 4)), int(rng.integers(1, 3))
            lanes = [main, cross, main, cross]
            prios = [3, 2, 3, 2]
            pockets = bool(rng.random() < 0.8)
        else:
            variant = str(rng.choice(["priority_stop", "allway_stop", "traffic_light", "priority"]))
            rot = float(rng.uniform(0.0, 360.0))
            angles = [
                rot,
                rot + 180.0 + float(rng.uniform(-10, 10)),
                rot + 270.0 + float(rng.uniform(-25, 25)),
            ]
            main = int(rng.integers(1, 3))
            lanes = [main, main, 1]
            prios = [3, 3, 1]
            pockets = variant == "traffic_light" and bool(rng.random() < 0.5)
        speeds = [speed * float(rng.uniform(0.85, 1.0)) for _ in angles]
        plain.node("C", 0.0, 0.0, variant)
        parking = _arms(plain, rng, angles, lanes, speeds, prios, pockets, 0.4, lane_width)
        feats, peds, bikes = _features(rng, speed)
        run_program(
            [binary("netconvert"), *plain.write(work, "tpl"), *common, *feats, "-o", net_file.name],
            work,
            "netconvert",
        )
        return Network(kind, variant, net_file, False, np.zeros((1, 2)), tuple(parking), (), peds, bikes)
    if kind is NetworkKind.MERGE:
        return _merge(rng, work, net_file, common, lane_width)
    return _netgenerate(kind, rng, work, net_file, common, seed)


def _merge(
    rng: np.random.Generator, work: Path, net_file: Path, common: list[str], lane_width: float
) -> Network:
    """Mainline W->M1->M2->E with an on-ramp R->M1 onto an acceleration lane that ends at M2."""
    highway = bool(rng.random() < 0.5)
    n = int(rng.integers(2, 5)) if highway else int(rng.integers(2, 4))
    speed = float(rng.uniform(25.0, 33.0)) if highway else float(rng.uniform(13.0, 17.0))
    ramp_speed = speed * float(rng.uniform(0.6, 0.8))
    acc = float(rng.uniform(120.0, 220.0))
    rot = float(rng.uniform(0.0, 360.0))
    c, s = math.cos(math.radians(rot)), math.sin(math.radians(rot))

    def p(x: float, y: float) -> tuple[float, float]:
        return c * x - s * y, s * x + c * y

    plain = _Plain()
    for nid, (x, y) in {
        "W": (-420.0, 0.0),
        "M1": (-acc / 2, 0.0),
        "M2": (acc / 2, 0.0),
        "E": (420.0, 0.0),
        "R": (-acc / 2 - 260.0, -float(rng.uniform(45.0, 80.0))),
    }.items():
        plain.node(nid, *p(x, y))
    side: tuple[str, ...] = (
        () if highway else (("pedestrian", "bicycle") if rng.random() < 0.5 else ("pedestrian",))
    )
    off = len(side)
    etype = "highway.motorway" if highway else ""
    plain.edge("W_M1", "W", "M1", n, speed, 3, lane_width=lane_width, extra_lanes=side, etype=etype)
    plain.edge("R_M1", "R", "M1", 1, ramp_speed, 1, lane_width=lane_width, etype=etype)
    plain.edge("M1_M2", "M1", "M2", n + 1, speed, 3, lane_width=lane_width, extra_lanes=side, etype=etype)
    plain.edge("M2_E", "M2", "E", n, speed, 3, lane_width=lane_width, extra_lanes=side, etype=etype)
    median = float(rng.uniform(1.0, 4.0)) if highway else 0.0
    plain.edge(
        "E_W",
        "E",
        "W",
        n,
        speed,
        3,
        lane_width=lane_width,
        extra_lanes=side,
        etype=etype,
        shape=[p(420.0, median), p(-420.0, median)],
    )
    for i in range(n):
        plain.connect("W_M1", off + i, "M1_M2", off + 1 + i)
        plain.connect("M1_M2", off + 1 + i, "M2_E", off + i)
    plain.connect("R_M1", 0, "M1_M2", off)
    if side:
        plain.connect("W_M1", 0, "M1_M2", 0)
        plain.connect("M1_M2", 0, "M2_E", 0)
        if off == 2:
            plain.connect("W_M1", 1, "M1_M2", 1)
            plain.connect("M1_M2", 1, "M2_E", 1)
    run_program(
        [binary("netconvert"), *plain.write(work, "tpl"), *common, "-o", net_file.name], work, "netconvert"
    )
    main_rate = n * float(rng.uniform(450.0, 1000.0)) * (1.0 if highway else 0.7)
    flows = (
        Flow(("W_M1", "M1_M2", "M2_E"), main_rate),
        Flow(("R_M1", "M1_M2", "M2_E"), float(rng.uniform(150, 450))),
        Flow(("E_W",), n * float(rng.uniform(400.0, 900.0)) * (1.0 if highway else 0.7)),
    )
    centres = np.array([p(-acc / 2, 0.0), p(acc / 2, 0.0)])
    return Network(
        NetworkKind.MERGE,
        "highway" if highway else "arterial",
        net_file,
        highway,
        centres,
        (),
        flows,
        pedestrians=not highway,
        bicycles=off == 2,
    )


def _netgenerate(
    kind: NetworkKind, rng: np.random.Generator, work: Path, net_file: Path, common: list[str], seed: int
) -> Network:
    speed = float(rng.uniform(11.0, 15.0))
    jtype = str(
        rng.choice(["traffic_light", "priority", "allway_stop", "traffic_light", "right_before_left"])
    )
    args = [
        binary("netgenerate"),
        "--seed",
        str(seed % (2**31)),
        "--default.speed",
        f"{speed:.2f}",
        "--default.lanenumber",
        str(int(rng.integers(1, 3))),
        "--default-junction-type",
        jtype,
    ]
    if kind is NetworkKind.GRID:
        args += [
            "--grid",
            "--grid.x-number",
            str(int(rng.integers(3, 5))),
            "--grid.y-number",
            str(int(rng.integers(3, 5))),
            "--grid.x-length",
            f"{rng.uniform(90, 150):.1f}",
            "--grid.y-length",
            f"{rng.uniform(90, 150):.1f}",
            "--grid.attach-length",
            f"{rng.uniform(60, 120):.1f}",
        ]
    elif kind is NetworkKind.SPIDER:
        args += [
            "--spider",
            "--spider.arm-number",
            str(int(rng.integers(4, 7))),
            "--spider.circle-number",
            str(int(rng.integers(2, 4))),
            "--spider.space-radius",
            f"{rng.uniform(70, 110):.1f}",
        ]
        if rng.random() < 0.5:
            args += ["--spider.omit-center"]
    else:
        args += [
            "--rand",
            "--rand.iterations",
            str(int(rng.integers(25, 60))),
            "--rand.min-distance",
            "90",
            "--rand.max-distance",
            "200",
            "--rand.min-angle",
            "60",
            "--random-lanenumber",
        ]
    feats, peds, bikes = _features(rng, speed)
    run_program([*args, *common, *feats, "-o", net_file.name], work, "netgenerate")
    import sumolib  # type: ignore[import-not-found]

    net = sumolib.net.readNet(str(net_file))
    pts = [n.getCoord() for n in net.getNodes() if len(n.getIncoming()) >= 3 and n.getType() != "dead_end"]
    if not pts:
        pts = [n.getCoord() for n in net.getNodes() if len(n.getIncoming()) >= 2] or [(0.0, 0.0)]
    centres = np.array(pts, dtype=np.float64)[:, :2]
    # prefer junctions near the middle of the network
    mid = centres.mean(axis=0)
    order = np.argsort(np.linalg.norm(centres - mid, axis=1), kind="stable")
    return Network(
        kind, jtype, net_file, False, centres[order[: max(1, min(6, len(order)))]], (), (), peds, bikes
    )
