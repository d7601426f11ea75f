"""The L2 size the adaptive PDSM's step blocks ask for (``solvers/cpu_cache.py``), read from a sysfs-like tree."""

from pathlib import Path

import pytest

from robrel_torch.solvers.cpu_cache import SYSFS_CACHES, l2_cache_bytes, parse_cache_size


@pytest.mark.parametrize("text, expected", [("1024K\n", 1 << 20), ("2048K", 2 << 20), ("2M", 2 << 20),
                                            ("512 KiB", 512 << 10), ("65536", 65536), ("32768K", 32 << 20)])
def test_sizes_as_sysfs_writes_them(text, expected):
    assert parse_cache_size(text) == expected


@pytest.mark.parametrize("text", ["", "big", "1.5M", "-1K", "12Q"])
def test_unreadable_sizes_are_none(text):
    assert parse_cache_size(text) is None


def _cache(root: Path, index: int, level: int, kind: str, size: str) -> None:
    d = root / f"index{index}"
    d.mkdir(parents=True)
    (d / "level").write_text(f"{level}\n")
    (d / "type").write_text(f"{kind}\n")
    (d / "size").write_text(f"{size}\n")


def test_the_level_2_cache_is_found_among_the_others(tmp_path):
    _cache(tmp_path, 0, 1, "Data", "48K")
    _cache(tmp_path, 1, 1, "Instruction", "32K")
    _cache(tmp_path, 2, 2, "Unified", "1024K")
    _cache(tmp_path, 3, 3, "Unified", "32768K")
    assert l2_cache_bytes(tmp_path) == 1 << 20


def test_an_instruction_only_level_2_is_not_the_data_cache(tmp_path):
    _cache(tmp_path, 0, 2, "Instruction", "64K")
    _cache(tmp_path, 1, 2, "Data", "2048K")
    assert l2_cache_bytes(tmp_path) == 2 << 20


def test_no_level_2_or_no_sysfs_is_none(tmp_path):
    _cache(tmp_path, 0, 1, "Data", "32K")
    assert l2_cache_bytes(tmp_path) is None
    assert l2_cache_bytes(tmp_path / "missing") is None
    broken = tmp_path / "broken"
    (broken / "index0").mkdir(parents=True)  # a level file that cannot be read
    assert l2_cache_bytes(broken) is None


def test_this_machine_answers_consistently():
    """Where Linux describes the caches the answer is a plausible L2 (16 KiB to 64 MiB); else None."""
    got = l2_cache_bytes()
    if not SYSFS_CACHES.exists():
        assert got is None
    elif got is not None:
        assert 16 << 10 <= got <= 64 << 20
