"""The GelSight SDK's calibration folder: what is written is read back the same, and each
way a folder can be wrong is one error naming the file and the fault."""

from __future__ import annotations

import numpy as np
import pytest

from plugins.estimator.calibration_folder import (
    CalibrationDataError,
    CircleLabel,
    Press,
    press_reldir,
    read_folder,
    write_folder,
    write_label,
)


def _folder(tmp_path, rng, count=3, labelled=(1,)):
    background = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
    presses = [
        Press(press_reldir(4.0, i), 4.0, rng.integers(0, 256, (24, 32, 3), dtype=np.uint8),
              CircleLabel(10.0 + i, 12.5, 6.0) if i in labelled else None)
        for i in range(count)
    ]  # fmt: skip
    write_folder(tmp_path, background, presses)
    return background, presses


def test_a_written_folder_reads_back_as_the_sdk_lays_it_out(tmp_path, rng):
    background, presses = _folder(tmp_path, rng)
    assert (tmp_path / "4.000mm" / "0" / "gelsight.png").is_file()
    assert (tmp_path / "catalog.csv").read_text().splitlines()[
        0
    ] == "experiment_reldir,diameter(mm)"
    folder = read_folder(tmp_path)
    assert np.array_equal(folder.background, background)  # RGB in, RGB out (BGR on disk)
    assert [p.reldir for p in folder.presses] == [p.reldir for p in presses]
    assert all(
        np.array_equal(a.image, b.image) for a, b in zip(folder.presses, presses, strict=True)
    )
    assert [p.label for p in folder.presses] == [None, CircleLabel(11.0, 12.5, 6.0), None]
    with np.load(tmp_path / "4.000mm" / "1" / "label.npz") as data:  # the SDK's own keys
        assert data["center"].tolist() == [11.0, 12.5] and data["radius"].tolist() == [6.0]


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda root: (root / "catalog.csv").unlink(), "no catalog"),
        (lambda root: (root / "catalog.csv").write_text("dir,d\n"), "line 1 must be"),
        (lambda root: (root / "catalog.csv").write_text(
            "experiment_reldir,diameter(mm)\n4.000mm/0,four\n"), "line 2: diameter 'four'"),
        (lambda root: (root / "catalog.csv").write_text(
            "experiment_reldir,diameter(mm)\n4.000mm/0,inf\n"), "not a calibration ball"),
        (lambda root: (root / "catalog.csv").write_text(
            "experiment_reldir,diameter(mm)\n../elsewhere,4\n"), "is not inside"),
        (lambda root: (root / "catalog.csv").write_text("experiment_reldir,diameter(mm)\n"),
         "no presses listed"),
        (lambda root: (root / "4.000mm" / "2" / "gelsight.png").write_bytes(b"not a png"),
         "gelsight.png: not an image"),
        (lambda root: (root / "background.png").unlink(), "background.png: no such image"),
        (lambda root: write_label(root / "4.000mm" / "0" / "label.npz",
                                  CircleLabel(500.0, 3.0, 5.0)), "is not on the 32×24 image"),
        (lambda root: np.savez(root / "4.000mm" / "0" / "label.npz", centre=[1, 2]),
         "not a label"),
    ],
)  # fmt: skip
def test_each_damage_to_a_folder_is_one_error_naming_the_file(tmp_path, rng, damage, message):
    _folder(tmp_path, rng)
    damage(tmp_path)
    with pytest.raises(CalibrationDataError, match=message):
        read_folder(tmp_path)


def test_a_press_of_another_size_than_the_background_is_refused(tmp_path, rng):
    import cv2

    _folder(tmp_path, rng)
    cv2.imwrite(str(tmp_path / "4.000mm" / "1" / "gelsight.png"), np.zeros((20, 32, 3), np.uint8))
    with pytest.raises(CalibrationDataError, match=r"4\.000mm/1/gelsight.png: 32×20 px"):
        read_folder(tmp_path)


def test_a_grey_press_is_refused_naming_it(tmp_path, rng):
    import cv2

    _folder(tmp_path, rng)
    grey = np.repeat(rng.integers(0, 256, (24, 32, 1), dtype=np.uint8), 3, axis=2)
    cv2.imwrite(str(tmp_path / "4.000mm" / "2" / "gelsight.png"), grey)
    with pytest.raises(CalibrationDataError, match=r"4\.000mm/2/gelsight.png: a grey image"):
        read_folder(tmp_path)
