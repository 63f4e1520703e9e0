from glob import glob

from setuptools import find_packages, setup

package_name = 'smog_drone_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/scenarios', glob('scenarios/*.*')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='smog maintainers',
    maintainer_email='smog-maintainers@example.org',
    description=open('package.xml').read().split('<description>')[1].split('</description>')[0],
    license='Apache-2.0',
    entry_points={
        'smog.fields': ['sim = smog_drone_sim.scenario:mission_fields'],
        'console_scripts': [
        'scenario_stats = smog_drone_sim.scenario_stats:main',
        'drone = smog_drone_sim.executables:drone',
        'mavlink_bridge = smog_drone_sim.executables:mavlink_bridge',
        'sitl = smog_drone_sim.sitl:main',
    ]},
)
