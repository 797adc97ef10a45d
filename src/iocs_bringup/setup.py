from setuptools import find_packages, setup

package_name = 'iocs_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    package_data={'iocs_bringup': ['web/*.html']},
    # The PyPI distributions it imports (versions: requirements-py.txt and its lock). The ROS 2
    # packages (on PyPI as ros-jazzy-*) and ours (not on PyPI) are declared in package.xml only.
    install_requires=['setuptools', 'numpy', 'PyYAML', 'matplotlib', 'rosbags', 'mcap'],
    zip_safe=True,
    maintainer='iocs maintainers',
    maintainer_email='maintainers@iocs.example.org',
    description='Orchestrator (the iocs command), recorder and run monitor of the IOCS system.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'iocs = iocs_bringup.cli:main',
            'iocs-recorder = iocs_bringup.recorder:main',
        ],
    },
)
