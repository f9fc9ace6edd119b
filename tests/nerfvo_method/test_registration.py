from __future__ import annotations

import os

from conftest import REPO


def test_method_and_dataparser_are_registered():
    from nerfstudio.plugins.registry import discover_methods
    from nerfstudio.plugins.registry_dataparser import discover_dataparsers

    methods, descriptions = discover_methods()
    assert "nerfvo" in methods
    assert "unavailable" not in descriptions["nerfvo"]
    config = methods["nerfvo"]
    assert type(config.pipeline.model).__name__ == "NerfVOModelConfig"
    assert type(config.pipeline.datamanager).__name__ == "NerfVODataManagerConfig"
    parsers, _ = discover_dataparsers()
    assert "nerfvo-data" in parsers


def test_readme_commands_exist_and_are_executable():
    readme = (REPO / "README.md").read_text()
    first_block = readme.split("```")[1]
    assert "./scripts/demo" in first_block and "./scripts/test" in first_block
    for script in ("scripts/demo", "scripts/test", ".ci/run"):
        path = REPO / script
        assert path.is_file() and os.access(path, os.X_OK), script
