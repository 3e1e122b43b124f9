"""The demo's comparison sheet: tiles where the columns say, titles above, PSNRs drawn on the composites."""

from __future__ import annotations

import numpy as np

from rigd.evaluate import COLUMNS, Score, comparison_sheet

GAP, HEADER = 4, 32


def _images():
    # one flat colour per tile, so every pixel of the sheet is known apart from the text
    colours = {"alpha": (0.2, 0.0, 0.0), "matte": (0.0, 0.2, 0.0), "truth": (0.0, 0.0, 0.2)}
    return {
        name: {key: np.full((8, 8, 3), np.array(c) * (k + 1), np.float32) for key, c in colours.items()}
        for k, name in enumerate(("sky", "checker"))
    }


def test_tiles_are_scaled_into_their_columns_under_the_titles():
    images = _images()
    sheet = comparison_sheet(images, tile=64)
    assert sheet.shape == (HEADER + 2 * (64 + GAP), 3 * 64 + 2 * GAP, 3) and sheet.dtype == np.float32
    for r, parts in enumerate(images.values()):
        top = HEADER + r * (64 + GAP)
        for c, (_, key) in enumerate(COLUMNS):
            left = c * (64 + GAP)
            # the lower half of the alpha and matte tiles and the truth tile's right part hold no text without scores
            np.testing.assert_array_equal(sheet[top + 40:top + 64, left:left + 64], np.broadcast_to(parts[key][0, 0], (24, 64, 3)))
    header = sheet[:HEADER]
    for c in range(3):  # each column has its title in black ink on the white header
        assert header[:, c * (64 + GAP):(c + 1) * 64 + c * GAP].min() < 0.2
    np.testing.assert_array_equal(sheet[HEADER + 64:HEADER + 64 + GAP], 1.0)  # the white gap between rows


def test_each_composite_gets_its_psnr_drawn_and_the_truth_none():
    images = _images()
    scores = [Score("sky", 31.0, 12.0), Score("checker", 20.0, 9.0)]
    plain, scored = comparison_sheet(images, tile=256), comparison_sheet(images, scores, tile=256)
    changed = np.any(plain != scored, axis=2)
    for r in range(2):
        top = HEADER + r * (256 + GAP)
        bottom = changed[top + 256 - 40:top + 256]  # the labels' band at the foot of each tile
        assert bottom[:, :256].any() and bottom[:, 256 + GAP:2 * 256 + GAP].any()
        assert not bottom[:, 2 * (256 + GAP):].any()
    # different figures draw differently: the text is the score, not a fixed stamp
    other = comparison_sheet(images, [Score("sky", 11.0, 12.0), scores[1]], tile=256)
    assert np.any(other[HEADER:HEADER + 256, 256 + GAP:2 * 256 + GAP] != scored[HEADER:HEADER + 256, 256 + GAP:2 * 256 + GAP])
