from setuptools import find_packages, setup

package_name = 'epuck_bridge'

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
    description='Bridge from cmd_vel to GCtronic e-puck robots (advanced sercom over RFCOMM), with a robot emulator.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'epuck-bridge = epuck_bridge.node:main',
        ],
    },
)
