"""The configs shipped in the package (`lerobot_lvtg/configs/`) are what the checkout's top-level `configs/`
shows, and `lvtg-configs` writes them out."""

from pathlib import Path

import pytest

from lerobot_lvtg.configs import CONFIG_DIR, CONFIG_GROUPS, packaged_configs
from lerobot_lvtg.scripts.lvtg_configs import write_configs
from lerobot_lvtg.utils.errors import OutputExistsError

TOP_LEVEL = Path(__file__).resolve().parents[1] / "configs"


def test_top_level_configs_are_the_shipped_ones():
    # One copy: the checkout's configs/<group> folders are links to the package's, so they cannot drift.
    for group in CONFIG_GROUPS:
        assert (TOP_LEVEL / group).resolve() == (CONFIG_DIR / group).resolve()
    top_level = {f"{g}/{p.name}" for g in CONFIG_GROUPS for p in sorted((TOP_LEVEL / g).iterdir())}
    assert top_level == set(packaged_configs()) and len(top_level) == 9


def test_write_configs_copies_and_refuses_to_clobber(tmp_path):
    written = write_configs(tmp_path / "configs")
    assert {p.relative_to(tmp_path / "configs").as_posix() for p in written} == set(packaged_configs())
    edited = tmp_path / "configs" / "robot" / "so101_follower_lvtg.yaml"
    edited.write_text("# mine\n")
    with pytest.raises(OutputExistsError, match=r"so101_follower_lvtg.yaml exists with other content"):
        write_configs(tmp_path / "configs")
    assert edited.read_text() == "# mine\n"
    write_configs(tmp_path / "configs", overwrite=True)
    assert edited.read_bytes() == (TOP_LEVEL / "robot" / "so101_follower_lvtg.yaml").read_bytes()
