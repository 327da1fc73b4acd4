from glob import glob

from setuptools import setup

package_name = 'umd_rpm'
packages = ['rpm_sim', 'rpm_observer', 'umd_localizer', 'umd_controller', 'msg_defs', 'bags',
            'umd_physics', 'rpm_driver', 'umd_run', 'umd_run.experiments']

setup(
    name=package_name,
    version='0.1.0',
    packages=packages,
    package_data={p: ['py.typed'] for p in packages},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.xml')),
    ],
    install_requires=['setuptools', 'numpy', 'scipy', 'mcap', 'rosbags', 'matplotlib', 'numba'],
    # umd_experiment --scheduler (Dask distributed); local --jobs needs nothing extra
    extras_require={'cluster': ['dask[distributed]']},
    zip_safe=True,
    maintainer='umd_rpm maintainers',
    maintainer_email='maintainers@umd-rpm.invalid',
    description='Sensorless localization and control of a magnetic milli-roller driven by a '
                'rotating permanent magnet.',
    license='Apache-2.0',
    python_requires='>=3.11',
    entry_points={
        'console_scripts': [
            'rpm_sim = rpm_sim.node:main',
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
        ],
    },
)
