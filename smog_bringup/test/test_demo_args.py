"""The demo's --grid and --resolution: passed to the launch and resolved into the
assimilator's parameters (which the report reads its grid from: test_geo_outputs)."""
import pytest

from smog_bringup import demo, launch_main


def test_the_demo_passes_the_grid_to_the_launch():
    args = demo.parse_args(['--grid', '20x15', '--resolution', '30'])
    arguments = demo.launch_arguments(args)
    assert (arguments['grid_width'], arguments['grid_height'], arguments['resolution']) == \
        (20, 15, 30.0)
    params = launch_main.assimilator_parameters(arguments)
    assert (params['grid_width'], params['grid_height'], params['resolution']) == (20, 15, 30.0)
    assert 'grid_width' not in demo.launch_arguments(demo.parse_args([]))   # the launch's own
    for bad in (['--grid', '0x3'], ['--grid', '20'], ['--resolution', '0']):
        with pytest.raises(SystemExit):
            demo.parse_args(bad)
