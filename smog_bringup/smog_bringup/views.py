"""The mission in standard messages that RViz and Foxglove draw without plugins (no rclpy).

Maps -> nav_msgs/OccupancyGrid. A PollutionMap's order (cell = row * width + col, row 0 south,
col 0 west) is OccupancyGrid's (row-major from cell (0, 0) at info.origin, columns along x =
east, rows along y = north), so data keeps the map's order. info.origin is the map's
south-west corner (z: its sensing height) with identity orientation, in its frame ('map',
ENU: REP 103/105); resolution, width and height are the map's.

Scale (SCALE = 100): linear over [0, max], max = the map's largest finite value:
    occupancy = rint(100 * clip(value / max, 0, 1)),  NaN or inf (unknown) -> -1,
    no positive finite value -> max 0 and every known cell 0.
100 is thus each map's own maximum: the colours show a map's shape, not its level. The max
travels with the grid as its legend, a text marker (ns 'legend', id LEGEND_SLOTS.index(name),
stamped like the map) reading '<name>: 0..100 = 0..<max> <unit>'.

Markers (visualization_msgs/MarkerArray, frame 'map'): every array is the whole scene, a
DELETEALL (ns '': RViz and Foxglove then clear everything on the topic) followed by
    ns 'drones'  id i  SPHERE at drone i's position in the latest GlobalState (grey: inactive);
    ns 'targets' id i  ARROW from there to the centre of its pending waypoint's cell (one of a
                       later step than the state's, and not a landing);
    ns 'tracks'  id i  LINE_STRIP through drone i's observation positions in step order
                       (from 2 points);
    ns 'legend'  id k  the scale of map LEGEND_SLOTS[k], as above.
i is the drone's index in the fleet (drone_<i>). Drone markers carry the stamp of the
GlobalState they show, and the episode shown is that state's (see Scene).
"""
from __future__ import annotations

import array
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import Point
from nav_msgs.msg import OccupancyGrid
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from smog_common.convert import FRAME_ID, map_values
from smog_common.grid import Grid
from smog_common.mission import MissionConfig
from smog_common.params import param
from smog_common.secure import KEYSTORE_DOC, SECURITY_DOC

SCALE = 100
UNKNOWN = -1
LEGEND_SLOTS = ('analysis', 'variance', 'background')
# tab10: drone i keeps one colour for its sphere, arrow and track.
PALETTE = ((0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
           (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5),
           (0.74, 0.74, 0.13), (0.09, 0.75, 0.81))
INACTIVE = (0.6, 0.6, 0.6, 0.5)


@dataclass(frozen=True)
class ViewsParams:
    """The views node's parameters (declared from here; see smog_common.params)."""

    n_drones: int = param(MissionConfig().n_drones, 'the fleet drone_0 .. drone_<n_drones - 1> '
                          'whose waypoints and observations are drawn')
    security: bool = param(True, SECURITY_DOC)
    keystore: str = param('', KEYSTORE_DOC)

    def __post_init__(self):
        if self.n_drones < 1:
            raise ValueError(f'n_drones must be >= 1, got {self.n_drones}')


def scale_max(values) -> float:
    """The value that maps to 100: the largest finite value, 0 when none is positive."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    known = v[np.isfinite(v)]
    return max(float(known.max()), 0.0) if known.size else 0.0


def occupancy(values) -> tuple[np.ndarray, float]:
    """(int8 occupancy in the values' order, max) of map values: the scale above."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    known = np.isfinite(v)
    vmax = scale_max(v)
    out = np.full(v.shape, UNKNOWN, dtype=np.int8)
    frac = np.clip(v[known] / vmax, 0.0, 1.0) if vmax > 0 else np.zeros(int(known.sum()))
    out[known] = np.rint(SCALE * frac).astype(np.int8)
    return out, vmax


def grid_msg(pmap) -> OccupancyGrid:
    """The OccupancyGrid of a smog_msgs/PollutionMap."""
    data, _ = occupancy(map_values(pmap))
    g = OccupancyGrid()
    g.header.stamp = pmap.header.stamp
    g.header.frame_id = pmap.header.frame_id or FRAME_ID
    g.info.map_load_time = pmap.header.stamp
    g.info.resolution = float(pmap.resolution)
    g.info.width, g.info.height = int(pmap.width), int(pmap.height)
    g.info.origin.position = Point(x=pmap.origin.x, y=pmap.origin.y, z=pmap.origin.z)
    g.info.origin.orientation.w = 1.0
    g.data = array.array('b', data.tobytes())
    return g


def legend_marker(name: str, pmap) -> Marker:
    """Map `name`'s scale as a text above the map's north edge, one line per LEGEND_SLOTS."""
    vmax = scale_max(map_values(pmap))
    k = LEGEND_SLOTS.index(name)
    res = float(pmap.resolution)
    m = _marker('legend', k, Marker.TEXT_VIEW_FACING, pmap.header.stamp, (1.0, 1.0, 1.0, 1.0))
    m.header.frame_id = pmap.header.frame_id or FRAME_ID
    m.pose.position = Point(x=pmap.origin.x + 0.5 * pmap.width * res,
                            y=pmap.origin.y + pmap.height * res + (k + 0.5) * 0.6 * res,
                            z=pmap.origin.z)
    m.scale.z = 0.4 * res
    m.text = f'{name}: 0..{SCALE} = 0..{vmax:.6g} {pmap.unit}'
    return m


@dataclass
class State:
    """What the markers need of one GlobalState, as arrays in fleet order."""

    episode: int
    step: int
    stamp: object           # builtin_interfaces/Time
    positions: np.ndarray   # (n_drones, 3) ENU m
    active: np.ndarray      # (n_drones,) bool
    grid: Grid


class Scene:
    """The episode as the markers show it: the latest state, waypoints and tracks.

    The GlobalState, the assimilator's, says which episode is shown: waypoints and readings of
    an older episode are ignored, those of a later one kept until its first state arrives. The
    latest state and waypoint win (each topic has one publisher, in order); the first reading
    of a step wins (replays and duplicates are ignored, as the assimilator ignores them). The
    update methods return whether what is shown may have changed.
    """

    def __init__(self, drone_ids):
        self.ids = list(drone_ids)
        self.state: State | None = None
        self.targets: dict[tuple, tuple] = {}   # (episode, i) -> (step, cell, land)
        self.tracks: dict[tuple, dict] = {}     # (episode, i) -> {step: (x, y, z)}

    def _index(self, drone_id: str, episode: int):
        """Drone drone_id's index, or None for a drone outside the fleet or a past episode."""
        if drone_id not in self.ids or (self.state is not None and episode < self.state.episode):
            return None
        return self.ids.index(drone_id)

    def update_state(self, episode: int, step: int, stamp, drone_ids, positions, active,
                     grid: Grid) -> bool:
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        if not (len(drone_ids) == len(pos) == len(active)) or set(self.ids) - set(drone_ids):
            return False    # not a state of this fleet
        order = [list(drone_ids).index(d) for d in self.ids]
        self.state = State(episode, step, stamp, pos[order], np.asarray(active, bool)[order],
                           grid)
        for store in (self.targets, self.tracks):
            for key in [k for k in store if k[0] < episode]:
                del store[key]
        return True

    def update_waypoint(self, drone_id: str, episode: int, step: int, cell: int,
                        land: bool) -> bool:
        i = self._index(drone_id, episode)
        if i is None:
            return False
        self.targets[(episode, i)] = (step, cell, land)
        return True

    def update_observation(self, drone_id: str, episode: int, step: int, xyz) -> bool:
        i = self._index(drone_id, episode)
        track = self.tracks.setdefault((episode, i), {}) if i is not None else None
        if track is None or step in track:
            return False
        track[step] = tuple(float(c) for c in xyz)
        return True

    def target(self, i: int):
        """(x, y, z) of drone i's pending target in the shown episode, or None."""
        s = self.state
        if s is None or not s.active[i] or (s.episode, i) not in self.targets:
            return None
        step, cell, land = self.targets[(s.episode, i)]
        if land or step <= s.step or not 0 <= cell < s.grid.n:
            return None
        x, y = s.grid.centre(cell)
        return float(x), float(y), float(s.positions[i, 2])

    def track(self, i: int) -> np.ndarray:
        """(k, 3) observation positions of drone i in the shown episode, in step order."""
        t = self.tracks.get((self.state.episode, i), {}) if self.state is not None else {}
        return np.array([t[k] for k in sorted(t)], dtype=np.float64).reshape(-1, 3)


def _marker(ns: str, i: int, kind: int, stamp, rgba) -> Marker:
    m = Marker(ns=ns, id=i, type=kind, action=Marker.ADD)
    m.header.stamp, m.header.frame_id = stamp, FRAME_ID
    m.pose.orientation.w = 1.0
    m.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
    return m


def _point(xyz) -> Point:
    return Point(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def markers_msg(scene: Scene, legends=()) -> MarkerArray:
    """The whole scene (see the module docstring) and the given legend markers."""
    out = [Marker(action=Marker.DELETEALL)]
    out[0].header.frame_id = FRAME_ID
    s = scene.state
    if s is not None:
        res = s.grid.resolution
        for i in range(len(scene.ids)):
            rgba = PALETTE[i % len(PALETTE)] + (1.0,)
            sphere = _marker('drones', i, Marker.SPHERE, s.stamp,
                             rgba if s.active[i] else INACTIVE)
            sphere.pose.position = _point(s.positions[i])
            sphere.scale.x = sphere.scale.y = sphere.scale.z = 0.4 * res
            out.append(sphere)
            target = scene.target(i)
            if target is not None:
                arrow = _marker('targets', i, Marker.ARROW, s.stamp, rgba)
                arrow.points = [_point(s.positions[i]), _point(target)]
                arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.08 * res, 0.2 * res, 0.25 * res
                out.append(arrow)
            track = scene.track(i)
            if len(track) >= 2:
                line = _marker('tracks', i, Marker.LINE_STRIP, s.stamp, rgba[:3] + (0.8,))
                line.points = [_point(p) for p in track]
                line.scale.x = 0.06 * res
                out.append(line)
    out += list(legends)
    return MarkerArray(markers=out)
