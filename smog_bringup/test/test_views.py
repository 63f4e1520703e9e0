"""The views' pure core: the 0..100 scale, the map order against OccupancyGrid's own
definition, the legend, and the marker scene built from plain values; and the node's rule
of converting only for a listener (no ROS graph)."""
import re
import subprocess
import sys

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from visualization_msgs.msg import Marker

from smog_bringup import views
from smog_common.convert import map_msg
from smog_common.grid import Grid

IDS = ['drone_0', 'drone_1', 'drone_2']
GRID = Grid(4, 3, 50.0, (100.0, -200.0))     # not square: a transposition would show


def test_scale_is_linear_from_zero_to_the_max_with_unknown_cells_minus_one():
    data, vmax = views.occupancy([0.0, 5.0, 10.0, np.nan, -3.0, np.inf, 2.5, 1 / 3])
    assert vmax == 10.0
    assert data.dtype == np.int8
    assert data.tolist() == [0, 50, 100, -1, 0, -1, 25, 3]


@pytest.mark.parametrize('values', [[0.0, 0.0], [-1.0, -2.0], [np.nan, np.nan], []])
def test_scale_without_a_positive_value_is_all_zero(values):
    data, vmax = views.occupancy(values)
    assert vmax == 0.0
    assert data.tolist() == [-1 if np.isnan(v) else 0 for v in values]


def _pmap(values, quantity='concentration', unit='ppm', stamp=Time(sec=7, nanosec=9)):
    return map_msg(GRID, values, stamp, quantity, unit, z=2.0)


def test_grid_geometry_is_the_pollution_maps():
    rng = np.random.default_rng(0)
    values = rng.gamma(2.0, 3.0, GRID.n)
    values[5] = np.nan
    g = views.grid_msg(_pmap(values))
    assert (g.header.frame_id, g.header.stamp) == ('map', Time(sec=7, nanosec=9))
    assert g.info.map_load_time == Time(sec=7, nanosec=9)
    assert (g.info.width, g.info.height, g.info.resolution) == (4, 3, 50.0)
    o = g.info.origin
    assert (o.position.x, o.position.y, o.position.z) == (100.0, -200.0, 2.0)
    assert (o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w) == (0, 0, 0, 1)
    v32 = values.astype(np.float32).astype(np.float64)
    expected, _ = views.occupancy(v32)
    assert list(g.data) == expected.tolist()


def test_grid_order_is_occupancy_grids_own():
    # nav_msgs/OccupancyGrid: row-major from cell (0, 0) at info.origin; index i + j * width is
    # the cell i along x, j along y. Each must hold the value of the smog cell there.
    values = np.arange(1.0, GRID.n + 1.0)
    g = views.grid_msg(_pmap(values))
    res, ox, oy = g.info.resolution, g.info.origin.position.x, g.info.origin.position.y
    for k, occ in enumerate(g.data):
        i, j = k % g.info.width, k // g.info.width
        cell = GRID.cell_of(ox + (i + 0.5) * res, oy + (j + 0.5) * res)
        assert occ == round(100 * values[cell] / values.max())
    assert list(g.data)[:4] == [8, 17, 25, 33]      # the south row, west to east


def test_legend_carries_the_max_at_the_maps_stamp():
    values = np.array([0.0, 1.5, 12.345678] + [np.nan] * (GRID.n - 3))
    pmap = _pmap(values, 'variance', 'ppm^2')
    m = views.legend_marker('variance', pmap)
    assert (m.ns, m.id, m.type) == ('legend', 1, Marker.TEXT_VIEW_FACING)
    assert m.header.stamp == pmap.header.stamp and m.header.frame_id == 'map'
    got = re.fullmatch(r'variance: 0\.\.100 = 0\.\.(\S+) ppm\^2', m.text)
    assert got and float(got.group(1)) == pytest.approx(12.345678, rel=1e-5)
    # above the map's north edge, over its middle
    assert m.pose.position.x == pytest.approx(100.0 + 2 * 50.0)
    assert m.pose.position.y > -200.0 + 3 * 50.0


def _state(scene, episode, step, positions, active=(True, True, True), ids=IDS, sec=1):
    return scene.update_state(episode, step, Time(sec=sec), ids, positions, list(active), GRID)


def _by(markers, ns):
    return {m.id: m for m in markers if m.ns == ns}


def _xyz(p):
    return (p.x, p.y, p.z)


def test_markers_show_drones_targets_and_tracks():
    scene = views.Scene(IDS)
    pos = [(125.0, -175.0, 2.0), (175.0, -175.0, 2.0), (225.0, -125.0, 2.0)]
    assert _state(scene, 0, 1, pos, active=(True, False, True), sec=5)
    # drone_0 flies to cell 6, drone_1 (inactive) had a waypoint, drone_2 lands
    assert scene.update_waypoint('drone_0', 0, 2, 6, False)
    assert scene.update_waypoint('drone_1', 0, 2, 3, False)
    assert scene.update_waypoint('drone_2', 0, 2, 0, True)
    # drone_0's readings out of order, one duplicate: the first reading of a step wins
    for step, xy in [(1, (125.0, -175.0)), (0, (125.0, -125.0)), (1, (0.0, 0.0))]:
        scene.update_observation('drone_0', 0, step, (*xy, 2.0))
    scene.update_observation('drone_2', 0, 0, (225.0, -125.0, 2.0))

    msg = views.markers_msg(scene, [views.legend_marker('analysis', _pmap(np.ones(GRID.n)))])
    first = msg.markers[0]
    assert (first.action, first.ns) == (Marker.DELETEALL, '')   # '' clears the whole topic
    assert all(m.header.frame_id == 'map' for m in msg.markers)

    spheres = _by(msg.markers, 'drones')
    assert sorted(spheres) == [0, 1, 2]
    for i, s in spheres.items():
        assert s.type == Marker.SPHERE and s.header.stamp == Time(sec=5)
        assert _xyz(s.pose.position) == pos[i]
    assert spheres[1].color.a < 1.0 and spheres[0].color.a == 1.0    # inactive: greyed
    assert (spheres[1].color.r, spheres[1].color.g) == views.INACTIVE[:2]

    targets = _by(msg.markers, 'targets')
    assert sorted(targets) == [0]           # not the inactive drone, not a landing
    a = targets[0]
    assert a.type == Marker.ARROW
    assert [_xyz(p) for p in a.points] == [pos[0], (*GRID.centre(6), 2.0)]

    tracks = _by(msg.markers, 'tracks')
    assert sorted(tracks) == [0]            # drone_2 has one point: no line yet
    assert tracks[0].type == Marker.LINE_STRIP
    assert [_xyz(p) for p in tracks[0].points] == [(125.0, -125.0, 2.0), (125.0, -175.0, 2.0)]
    assert _by(msg.markers, 'legend')[0].text.startswith('analysis: ')

    # the drone arrives: its waypoint is answered, no more target
    assert _state(scene, 0, 2, [(*GRID.centre(6), 2.0)] + pos[1:], sec=6)
    assert not _by(views.markers_msg(scene).markers, 'targets')


def test_a_new_episode_starts_an_empty_scene_and_the_old_one_is_ignored():
    scene = views.Scene(IDS)
    pos = [(125.0, -175.0, 2.0)] * 3
    _state(scene, 0, 4, pos)
    for step in (0, 1):
        scene.update_observation('drone_1', 0, step, (125.0, -175.0 + 50 * step, 2.0))
    # episode 1's first readings may come before its first state: kept, not yet shown
    assert scene.update_observation('drone_1', 1, 0, (275.0, -75.0, 2.0))
    assert scene.update_observation('drone_1', 1, 1, (225.0, -75.0, 2.0))
    assert [len(t.points) for t in _by(views.markers_msg(scene).markers, 'tracks').values()] \
        == [2]
    assert _by(views.markers_msg(scene).markers, 'tracks')[1].points[0].x == 125.0
    assert _state(scene, 1, 0, pos)
    tracks = _by(views.markers_msg(scene).markers, 'tracks')
    assert [_xyz(p) for p in tracks[1].points] == [(275.0, -75.0, 2.0), (225.0, -75.0, 2.0)]
    # anything of episode 0 is now stale; a later state always wins within the episode
    assert not scene.update_observation('drone_1', 0, 2, (0.0, 0.0, 2.0))
    assert not scene.update_waypoint('drone_1', 0, 5, 3, False)
    assert _state(scene, 0, 9, pos) and scene.state.episode == 0   # the latest state wins


def test_states_of_another_fleet_and_unknown_drones_are_ignored():
    scene = views.Scene(IDS)
    assert not _state(scene, 0, 0, [(0.0, 0.0, 0.0)] * 2, active=(True, True),
                      ids=IDS[:2])
    assert not _state(scene, 0, 0, [(0.0, 0.0, 0.0)] * 3, active=(True,))
    assert not scene.update_observation('drone_7', 0, 0, (0.0, 0.0, 0.0))
    assert not scene.update_waypoint('drone_7', 0, 1, 0, False)
    assert views.markers_msg(scene).markers[0].action == Marker.DELETEALL
    assert len(views.markers_msg(scene).markers) == 1
    # the state's drone order need not be the fleet's
    assert _state(scene, 0, 0, [(1.0, 0, 0), (2.0, 0, 0), (3.0, 0, 0)],
                  ids=['drone_2', 'drone_0', 'drone_1'])
    spheres = _by(views.markers_msg(scene).markers, 'drones')
    assert [spheres[i].pose.position.x for i in range(3)] == [2.0, 3.0, 1.0]


def test_views_core_does_not_import_rclpy():
    code = ('import sys, smog_bringup.views; '
            'sys.exit(any(m.split(".")[0] == "rclpy" for m in sys.modules))')
    assert subprocess.run([sys.executable, '-c', code]).returncode == 0


def test_params_refuse_an_empty_fleet():
    assert views.ViewsParams().n_drones == 3
    with pytest.raises(ValueError, match='n_drones'):
        views.ViewsParams(n_drones=0)


class _Pub:
    def __init__(self):
        self.subscribers, self.sent = 0, []

    def get_subscription_count(self):
        return self.subscribers

    def publish(self, msg):
        self.sent.append(msg)


class _Node:
    def create_publisher(self, *args, event_callbacks):
        self.pub, self.matched = _Pub(), event_callbacks.matched
        return self.pub


def test_a_view_is_built_only_for_a_listener_and_sent_to_a_new_one():
    from types import SimpleNamespace

    from smog_bringup.views_node import View
    node, built = _Node(), []
    view = View(node, None, '/t', None, lambda: built.append(1) or len(built))
    view.update()
    assert built == [] and node.pub.sent == []          # nobody listens: no conversion
    node.pub.subscribers = 1
    node.matched(SimpleNamespace(current_count_change=1))
    assert node.pub.sent == [1]                          # the newcomer gets it at once
    view.update()
    node.matched(SimpleNamespace(current_count_change=-1))
    assert node.pub.sent == [1, 2]                       # a viewer leaving sends nothing
