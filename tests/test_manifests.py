"""Every package.xml and setup.py declares what its package imports (scripts/check_manifests.py)."""

import importlib.util

from conftest import REPO


def test_manifests_declare_every_import():
    spec = importlib.util.spec_from_file_location('check_manifests', REPO / 'scripts' / 'check_manifests.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.check() == []
