#!/usr/bin/env python3
"""Check that every ament_python package declares what its modules import (``make lock-check``).

For ``src/<pkg>/<pkg>/**/*.py``: each imported ROS package or one of ours must be an exec_depend (or
depend) of ``src/<pkg>/package.xml``; each other third-party module must be there by its rosdep key
and in ``install_requires`` of ``src/<pkg>/setup.py`` by its PyPI name, which requirements-py.txt must
hold. Declarations that no module imports are listed, not refused (some types are imported by name
at run time). Standard library only; exit 1 on a missing declaration or an unknown import.
"""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# Third-party modules: import name -> (rosdep key, PyPI distribution). The -pip keys install from PyPI.
MODULES = {
    'numpy': ('python3-numpy', 'numpy'),
    'yaml': ('python3-yaml', 'PyYAML'),
    'cv2': ('python3-opencv', 'opencv-python-headless'),
    'serial': ('python3-serial', 'pyserial'),
    'matplotlib': ('python3-matplotlib', 'matplotlib'),
    # Pillow is a dependency of matplotlib (always installed with it from PyPI); apt has its own key.
    'PIL': ('python3-pil', 'matplotlib'),
    'tqdm': ('python3-tqdm', 'tqdm'),
    'rosbags': ('python3-rosbags-pip', 'rosbags'),
    'mcap': ('python3-mcap-pip', 'mcap'),
}
# ROS 2 packages imported under their own names (besides *_msgs, *_srvs, *_interfaces).
ROS = {'rclpy'}


def canonical(name: str) -> str:
    return re.sub(r'[-_.]+', '-', name).lower()


def imported_modules(package_dir: Path) -> set[str]:
    """Top-level names of the absolute imports in a package's modules."""
    names = set()
    for path in package_dir.rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split('.')[0])
    return names


def declared_keys(package_xml: Path) -> set[str]:
    root = ET.parse(package_xml).getroot()
    return {e.text.strip() for tag in ('exec_depend', 'depend') for e in root.iter(tag) if e.text}


def install_requires(setup_py: Path) -> set[str]:
    for node in ast.walk(ast.parse(setup_py.read_text(), str(setup_py))):
        if isinstance(node, ast.keyword) and node.arg == 'install_requires':
            return {canonical(re.split(r'[<>=!~;\[ ]', r)[0]) for r in ast.literal_eval(node.value)}
    return set()


def requirement_names(path: Path) -> set[str]:
    lines = (line.split('#', 1)[0].strip() for line in path.read_text().splitlines())
    return {canonical(re.split(r'[<>=!~;\[ ]', line)[0]) for line in lines if line}


def check() -> list[str]:
    ours = {p.parent.name for p in (REPO / 'src').glob('*/package.xml')}
    pypi_inputs = requirement_names(REPO / 'requirements-py.txt')
    problems = []
    for package_xml in sorted((REPO / 'src').glob('*/package.xml')):
        pkg = package_xml.parent.name
        module_dir = package_xml.parent / pkg
        if not (package_xml.parent / 'setup.py').exists():
            continue  # ament_cmake (iocs_msgs): its dependencies are the .msg files'
        imports = imported_modules(module_dir) - set(sys.stdlib_module_names) - {pkg}
        keys, dists = set(), set()
        for name in sorted(imports):
            if name in MODULES:
                keys.add(MODULES[name][0])
                dists.add(canonical(MODULES[name][1]))
            elif name in ours or name in ROS or re.search(r'_(msgs|srvs|interfaces)$', name):
                keys.add(name)
            else:
                problems.append(f'{pkg}: imports {name!r}, which scripts/check_manifests.py does not know')
        declared = declared_keys(package_xml)
        for key in sorted(keys - declared):
            problems.append(f'{pkg}: package.xml lacks <exec_depend>{key}</exec_depend>')
        if unused := sorted(declared - keys):
            print(f'[manifests] {pkg}: declared, not imported by name: {", ".join(unused)}', file=sys.stderr)
        requires = install_requires(package_xml.parent / 'setup.py')
        for dist in sorted(dists - requires):
            problems.append(f'{pkg}: setup.py install_requires lacks {dist!r}')
        for dist in sorted(requires - {'setuptools'} - pypi_inputs):
            problems.append(f'{pkg}: setup.py requires {dist!r}, which requirements-py.txt does not hold')
    return problems


def main() -> int:
    problems = check()
    for p in problems:
        print(f'[manifests] {p}', file=sys.stderr)
    print('[manifests] ' + ('FAILED' if problems else 'OK: every package declares what it imports'), file=sys.stderr)
    return 1 if problems else 0


if __name__ == '__main__':
    sys.exit(main())
