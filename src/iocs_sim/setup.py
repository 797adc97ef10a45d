from setuptools import find_packages, setup

package_name = 'iocs_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    # The PyPI distributions it imports (versions: requirements-py.txt and its lock). The ROS 2
    # packages (on PyPI as ros-jazzy-*) and ours (not on PyPI) are declared in package.xml only.
    install_requires=['setuptools', 'numpy', 'matplotlib', 'tqdm'],
    zip_safe=True,
    maintainer='iocs maintainers',
    maintainer_email='maintainers@iocs.example.org',
    description='Kinematic unicycle simulator standing in for camera and robots, and the batch simulator.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'iocs-sim = iocs_sim.node:main',
        ],
    },
)
