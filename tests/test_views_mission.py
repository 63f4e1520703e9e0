"""The views node in the mission the launch file brings up: what RViz and Foxglove get on
/smog/view/* is the smog messages' content (each map scaled to 0..100, the drones where the
global state of the same stamp puts them, the tracks through the observations), a viewer that
comes late is sent the current views at once, and views:=false leaves the node out."""
import os
import re
import subprocess
import sys
from collections import defaultdict

import numpy as np
import pytest
from mission_harness import Mission, Observer
from nav_msgs.msg import OccupancyGrid
from visualization_msgs.msg import Marker, MarkerArray

from smog_common.convert import map_grid, map_values
from smog_common.qos import OBSERVER, OBSERVER_VOLATILE
from smog_msgs.msg import PollutionMap

N = 3
GRIDS = ('analysis', 'variance', 'background')


class Viewer(Observer):
    """What a viewer receives on the view topics (and the background map)."""

    def __init__(self):
        topics = [(f'/smog/view/{g}_grid', OccupancyGrid, OBSERVER) for g in GRIDS]
        topics += [('/smog/view/markers', MarkerArray, OBSERVER_VOLATILE),
                   ('/smog/background', PollutionMap, OBSERVER)]
        super().__init__(N, topics, name='views_viewer')


@pytest.fixture
def observer():
    obs = Observer(N)
    yield obs
    obs.close()


@pytest.fixture
def viewer():
    v = Viewer()
    yield v
    v.close()


def _key(stamp):
    return (stamp.sec, stamp.nanosec)


def _scaled(pmap):
    """The documented scale, written out independently of views.occupancy."""
    v = map_values(pmap)
    known = np.isfinite(v)
    top = max(v[known].max(), 0.0) if known.any() else 0.0
    frac = np.clip(v / top, 0.0, 1.0) if top > 0 else np.zeros_like(v)
    return np.where(known, np.rint(100 * frac), -1).astype(int).tolist(), top


def _check_grid(grid, pmap):
    assert grid.header.frame_id == 'map' and _key(grid.header.stamp) == _key(pmap.header.stamp)
    assert (grid.info.width, grid.info.height) == (pmap.width, pmap.height)
    assert grid.info.resolution == pmap.resolution
    o = grid.info.origin
    assert (o.position.x, o.position.y, o.position.z) == (pmap.origin.x, pmap.origin.y,
                                                          pmap.origin.z)
    assert o.orientation.w == 1.0
    assert list(grid.data) == _scaled(pmap)[0]


def _xyz(p):
    return (p.x, p.y, p.z)


def _tracks(observer):
    """Per drone, its observation positions in step order (the first reading of a step)."""
    out = {}
    for i in range(N):
        by_step = {}
        for o in observer.get(f'/drone_{i}/observation'):
            if o.drone_id == f'drone_{i}':  # what the views node draws (it refuses the rest)
                by_step.setdefault(o.step, _xyz(o.position))
        out[i] = [by_step[s] for s in sorted(by_step)]
    return out


def _legend_max(marker):
    got = re.fullmatch(r'(\w+): 0\.\.100 = 0\.\.(\S+) (\S+)', marker.text)
    assert got, marker.text
    return got.group(1), float(got.group(2))


def _check_markers(arr, states, tracks, waypoints, maps):
    """One MarkerArray against the smog messages: states and maps by stamp, tracks a prefix."""
    first, rest = arr.markers[0], arr.markers[1:]
    assert first.action == Marker.DELETEALL and first.ns == ''
    assert all(m.header.frame_id == 'map' and m.action == Marker.ADD for m in rest)
    by_ns = defaultdict(dict)
    for m in rest:
        by_ns[m.ns][m.id] = m
    assert set(by_ns) <= {'drones', 'targets', 'tracks', 'legend'}
    for m in by_ns['legend'].values():
        name, top = _legend_max(m)
        assert top == pytest.approx(_scaled(maps[name][_key(m.header.stamp)])[1], rel=1e-5)
    if not by_ns['drones']:
        return None
    stamp = _key(by_ns['drones'][0].header.stamp)
    state = states[stamp]
    assert sorted(by_ns['drones']) == list(range(N))
    for i, s in by_ns['drones'].items():
        assert s.type == Marker.SPHERE and _key(s.header.stamp) == stamp
        assert _xyz(s.pose.position) == _xyz(state.positions[i])
        assert (s.color.a == 1.0) == state.active[i]
    grid = map_grid(state.analysis)
    for i, a in by_ns['targets'].items():
        assert a.type == Marker.ARROW and state.active[i]
        assert _xyz(a.points[0]) == _xyz(state.positions[i])
        ends = {(*grid.centre(w.cell), state.positions[i].z) for w in waypoints[i]
                if w.step > state.step and not w.land}
        assert _xyz(a.points[1]) in ends
    for i, line in by_ns['tracks'].items():
        points = [_xyz(p) for p in line.points]
        assert line.type == Marker.LINE_STRIP and len(points) >= 2
        assert points == tracks[i][:len(points)]
    return state, by_ns


def test_views_are_the_missions_messages(observer, viewer):
    # Slots of ~0.15 s wall: a waypoint is pending long enough to be drawn, and the latched
    # (depth 1) global state is never replaced before every subscriber has it.
    mission = Mission(n_drones=N, mode='lawnmower', seed=3, episodes=1, time_scale=0.01)
    try:
        assert mission.wait(120) == 0, mission.output[-4000:]
        observer.wait_for(lambda o: any(s.done for s in o.get('/smog/global_state')), 10,
                          'the final global state')
    finally:
        mission.kill()
    assert 'Traceback' not in mission.output, mission.output[-4000:]
    assert any('[views-' in line and 'finished cleanly' in line for line in mission.lines)

    states = observer.get('/smog/global_state')
    final = states[-1]
    assert final.done and len(states) > 3
    # Everything the views node had published has arrived by now (it is gone): the last
    # grids are the final state's maps.
    viewer.wait_for(lambda v: all(v.get(f'/smog/view/{g}_grid') for g in GRIDS), 5,
                    'the grids')
    by_stamp = {_key(s.header.stamp): s for s in states}
    background = viewer.get('/smog/background')[-1]
    maps = {'analysis': {k: s.analysis for k, s in by_stamp.items()},
            'variance': {k: s.variance for k, s in by_stamp.items()},
            'background': {_key(background.header.stamp): background}}
    for g in GRIDS:
        grids = viewer.get(f'/smog/view/{g}_grid')
        for grid in grids:
            _check_grid(grid, maps[g][_key(grid.header.stamp)])
        assert _key(grids[-1].header.stamp) == \
            _key((background if g == 'background' else final).header.stamp)

    tracks = _tracks(observer)
    waypoints = {i: observer.get(f'/drone_{i}/waypoint') for i in range(N)}
    arrays = viewer.get('/smog/view/markers')
    checked = [_check_markers(a, by_stamp, tracks, waypoints, maps) for a in arrays]
    shown = [c for c in checked if c is not None]
    assert shown, 'no marker array showed the drones'
    assert any(by_ns['targets'] for _, by_ns in shown), 'no target was ever shown'
    # The last array is the end of the mission: every drone down, every reading in its track.
    state, by_ns = checked[-1]
    assert _key(state.header.stamp) == _key(final.header.stamp)
    assert not by_ns['targets']
    assert all(len(tracks[i]) >= 2 for i in range(N))
    assert {i: [_xyz(p) for p in m.points] for i, m in by_ns['tracks'].items()} == tracks
    assert sorted(_legend_max(m)[0] for m in by_ns['legend'].values()) == sorted(GRIDS)


def test_a_late_viewer_is_sent_the_current_views(observer):
    # Real time: after step 0 the drones fly for over ten seconds, and nothing is published.
    mission = Mission(n_drones=N, mode='lawnmower', time_scale=1.0)
    viewer = None
    try:
        observer.wait_for(lambda o: o.get('/smog/global_state'), 60, 'the first global state')
        viewer = Viewer()
        # The drones come with the views node's first global state, which may follow the
        # first (legend-only) scene it sends the viewer.
        viewer.wait_for(lambda v: v.get('/smog/view/analysis_grid') and any(
            m.ns == 'drones' for a in v.get('/smog/view/markers') for m in a.markers),
            8, 'the views')
        states = observer.get('/smog/global_state')
        assert [s.step for s in states] == [0], 'the drones should still be in flight'
        mission.interrupt()
        assert mission.wait(60) == 0, mission.output[-4000:]
    finally:
        mission.kill()
        if viewer is not None:
            viewer.close()
    assert 'Traceback' not in mission.output, mission.output[-4000:]
    stamp = _key(states[0].header.stamp)
    grid = viewer.get('/smog/view/analysis_grid')[-1]
    _check_grid(grid, states[0].analysis)
    spheres = [m for m in viewer.get('/smog/view/markers')[-1].markers if m.ns == 'drones']
    assert len(spheres) == N and all(_key(m.header.stamp) == stamp for m in spheres)


def test_views_false_leaves_the_node_out(tmp_path):
    def nodes(*args):
        out = subprocess.run([sys.executable, '-m', 'smog_bringup.launch_main', '--dry-run',
                              *args], capture_output=True, text=True, check=True,
                             env={**os.environ, 'SMOG_LAUNCH_PARAMS_DIR': str(tmp_path)}).stdout
        return re.findall(r'^\[(\w+)-\d+\]', out, flags=re.M)
    assert nodes().count('views') == 1
    assert 'views' not in nodes('views:=false')
    assert len(nodes()) == len(nodes('views:=false')) + 1
