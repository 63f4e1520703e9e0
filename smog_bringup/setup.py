from glob import glob

from setuptools import find_packages, setup

package_name = 'smog_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='smog maintainers',
    maintainer_email='smog-maintainers@example.org',
    description=open('package.xml').read().split('<description>')[1].split('</description>')[0],
    license='Apache-2.0',
    entry_points={'console_scripts': [
        'launch = smog_bringup.launch_main:main',
        'views = smog_bringup.executables:views',
        'fleet = smog_bringup.executables:fleet',
    ]},
)
