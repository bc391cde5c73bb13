"""The configs shipped in the package (`lerobot_lvtg/configs/`) are the top-level `configs/`, byte for byte,
and `lvtg-configs` writes them out."""

from pathlib import Path

import pytest

from lerobot_lvtg.configs import CONFIG_GROUPS, packaged_configs
from lerobot_lvtg.scripts.lvtg_configs import write_configs
from lerobot_lvtg.utils.errors import OutputExistsError

TOP_LEVEL = Path(__file__).resolve().parents[1] / "configs"


def test_shipped_configs_are_the_top_level_ones():
    top_level = {f"{g}/{p.name}": p for g in CONFIG_GROUPS for p in sorted((TOP_LEVEL / g).iterdir())}
    shipped = packaged_configs()
    assert set(shipped) == set(top_level), "copy configs/ into lerobot_lvtg/configs/ (or remove the extra)"
    for rel, path in shipped.items():
        assert path.read_bytes() == top_level[rel].read_bytes(), (
            f"lerobot_lvtg/configs/{rel} differs from configs/{rel}"
        )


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
