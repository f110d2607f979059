"""render_scene writes a PNG that shows the scene (checked by eye during development; here:
the file is a real, non-blank image)."""

from __future__ import annotations

import numpy as np
import pytest

from scenes.render import render_scene


@pytest.mark.parametrize("scene_type", ["cubby", "dresser"])
def test_render_scene_writes_a_png(tmp_path, scene_type):
    import matplotlib.image as mpimg

    out = render_scene(scene_type, 3, tmp_path / f"{scene_type}.png")
    assert out.exists() and out.stat().st_size > 20_000
    img = mpimg.imread(out)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 600
    assert np.std(img[..., :3]) > 0.02  # not a blank canvas


def test_render_scene_rejects_unknown_types(tmp_path):
    from scenes import SceneConfigError

    with pytest.raises(SceneConfigError, match="valid scene types"):
        render_scene("kitchen", 0, tmp_path / "x.png")
