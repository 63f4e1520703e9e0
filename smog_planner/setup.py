from setuptools import find_packages, setup

package_name = 'smog_planner'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/checkpoints', ['checkpoints/da-iql-cells-3x2000.pt',
                                                    'checkpoints/da-iql-distill-3x500.pt',
                                                    'checkpoints/da-iql-distill-3x2000.pt',
                                                    'checkpoints/README.md']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='smog maintainers',
    maintainer_email='smog-maintainers@example.org',
    description=open('package.xml').read().split('<description>')[1].split('</description>')[0],
    license='Apache-2.0',
    entry_points={'console_scripts': [
        'policy = smog_planner.executables:policy',
    ]},
)
