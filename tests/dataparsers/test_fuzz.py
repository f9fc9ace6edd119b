"""Corrupted copies of every layout's fixture: only the project's own DataError may come out."""

from __future__ import annotations

import random
import shutil
import zlib

import pytest

from dataparsers.detect import open_stream
from dataparsers.stream import DataError
from layouts import LAYOUTS


def _corrupt(root, rng: random.Random) -> str:
    files = sorted(p for p in root.rglob("*") if p.is_file())
    target = rng.choice(files)
    kind = rng.choice(["delete", "truncate", "garbage", "nan", "word", "drop_line", "swap_lines", "empty"])
    data = target.read_bytes()
    if kind == "delete":
        target.unlink()
    elif kind == "truncate":
        target.write_bytes(data[: rng.randrange(max(len(data), 1))])
    elif kind == "garbage":
        target.write_bytes(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200))))
    elif kind == "empty":
        target.write_bytes(b"")
    else:
        try:
            lines = data.decode().splitlines()
        except UnicodeDecodeError:
            target.write_bytes(data[:10])
            return f"{kind}->cut {target.name}"
        if not lines:
            return f"{kind} on empty {target.name}"
        i = rng.randrange(len(lines))
        words = lines[i].split()
        if kind in ("nan", "word") and words:
            words[rng.randrange(len(words))] = "nan" if kind == "nan" else "abc"
            lines[i] = " ".join(words)
        elif kind == "drop_line":
            del lines[i]
        elif kind == "swap_lines" and len(lines) > 2:
            j = rng.randrange(len(lines))
            lines[i], lines[j] = lines[j], lines[i]
        target.write_text("\n".join(lines) + "\n")
    return f"{kind} {target.relative_to(root)}"


@pytest.mark.parametrize("name", list(LAYOUTS))
def test_corrupted_fixtures_raise_only_data_errors(name, tiny_sequence, tmp_path):
    pristine = LAYOUTS[name](tiny_sequence, tmp_path / "pristine")
    rng = random.Random(zlib.crc32(name.encode()))  # the same corruptions in every run (hash() is salted)
    for trial in range(12):
        root = tmp_path / f"trial{trial}"
        shutil.copytree(pristine, root)
        what = [_corrupt(root, rng) for _ in range(rng.randrange(1, 3))]
        try:
            stream = open_stream(root)
            for i in range(len(stream)):
                stream.image(i)
                stream.gt_depth(i)
        except DataError as err:
            assert str(root) in str(err) or root.name in str(err), (what, err)
        except Exception as err:  # noqa: BLE001
            pytest.fail(f"{name} {what}: {type(err).__name__}: {err}")
        shutil.rmtree(root)
