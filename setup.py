from glob import glob

from setuptools import find_packages, setup

package_name = 'umd_rpm'
# Every package and subpackage (a plain list once left umd_run.experiments out of non-editable
# installs); test/ and bench/ are not installed.
packages = find_packages(exclude=['test', 'test.*', 'bench', 'bench.*'])

setup(
    name=package_name,
    version='0.1.0',
    packages=packages,
    package_data={**{p: ['py.typed'] for p in packages},
                  'umd_physics': ['py.typed', 'data/*.npz']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.xml')),
    ],
    install_requires=['setuptools', 'numpy', 'scipy', 'mcap', 'rosbags', 'matplotlib', 'numba',
                      'foxglove-sdk'],
    # umd_experiment --scheduler (Dask distributed); local --jobs needs nothing extra
    extras_require={'cluster': ['dask[distributed]']},
    maintainer='umd_rpm maintainers',
    maintainer_email='maintainers@umd-rpm.invalid',
    description='Sensorless localization and control of a magnetic milli-roller driven by a '
                'rotating permanent magnet.',
    license='Apache-2.0',
    python_requires='>=3.11',
    entry_points={
        'console_scripts': [
            'rpm_sim = rpm_sim.node:main',
            'rpm_stage = rpm_stage.node:main',
            'rpm_observer = rpm_observer.node:main',
            'umd_localizer = umd_localizer.node:main',
            'umd_controller = umd_controller.node:main',
            'umd_graph = umd_run.graph:main',
            'umd_experiment = umd_run.experiments:main',
            'umd_bag_record = bags.recorder:main',
            'umd_bag_play = bags.player:main',
            'umd_reestimate = bags.reestimate:main',
            'umd_bag_info = bags.info:main',
            'umd_driver_check = rpm_driver.check:main',
            'rpm_driver_adapter = rpm_driver.adapter:main',
            'umd_foxglove = umd_viz.foxglove_node:main',
            'umd_calibrate = bags.calibrate:main',
        ],
    },
)
