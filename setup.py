"""ament_python package setup for vehicle_sysid (also installable with plain pip)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'vehicle_sysid'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['tests', 'tests.*', 'benchmarks']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/config/formats', glob('config/formats/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.py')),
        ('share/' + package_name + '/msg_defs', glob('msg_defs/vehicle_sysid_msgs/msg/*.msg')),
    ],
    install_requires=['setuptools', 'numpy', 'scipy', 'numba', 'pyyaml', 'matplotlib'],
    zip_safe=True,
    maintainer='vehicle_sysid developers',
    maintainer_email='dev@vehicle-sysid.org',
    description='Pitch-plane hydrodynamic coefficient identification for underwater vehicles.',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            'vehicle-sysid = vehicle_sysid.cli:main',
            'simulator = vehicle_sysid.nodes.simulator:main',
            'autopilot = vehicle_sysid.nodes.autopilot:main',
            'identifier = vehicle_sysid.nodes.identifier:main',
            'recorder = vehicle_sysid.nodes.recorder:main',
        ],
    },
)
