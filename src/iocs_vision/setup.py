from setuptools import find_packages, setup

package_name = 'iocs_vision'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='iocs maintainers',
    maintainer_email='maintainers@iocs.example.org',
    description='Top-view camera: ORB or ArUco markers to agent poses in metres, calibration, rendered camera.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'iocs-markers = iocs_vision.markers:main',
            'iocs-calibrate = iocs_vision.calibrate:main',
        ],
    },
)
