"""Calibration labels come from sphere geometry only; the shipped MLP reconstructs a sphere."""

from __future__ import annotations

import numpy as np

from plugins.estimator.calibration import label_frame, sphere_height_map, sphere_presses
from plugins.estimator.gradient_models import load_model
from plugins.sensor.taxim_sensor import MM_PER_PIXEL, gradients, no_contact_image, render


def test_labels_are_the_spheres_gradients_inside_the_contact():
    bg = no_contact_image()
    center, depth = (150.0, 110.0), 0.8
    img, gel, _ = render(sphere_height_map(center, 2.0).astype(np.float32), depth)
    frame = label_frame(img, bg, center, depth)
    inner = frame.label_mask & ((frame.gx != 0) | (frame.gy != 0))
    true_gx, true_gy = gradients(gel, MM_PER_PIXEL)
    # inside the rigid contact the rendered gel is the sphere: labels match its gradients
    assert np.median(np.abs(frame.gx[inner] - true_gx[inner])) < 0.05
    assert np.median(np.abs(frame.gy[inner] - true_gy[inner])) < 0.05
    assert inner.sum() > 500


def test_shipped_mlp_reconstructs_a_sphere_press_it_never_saw():
    model = load_model("mlp")
    frames, bg = sphere_presses(2, seed=999)
    for f in frames:
        gx, gy = model.predict(f.image, bg)
        m = f.label_mask & ((f.gx != 0) | (f.gy != 0))
        assert np.mean(np.abs(gx[m] - f.gx[m])) < 0.1
        assert np.mean(np.abs(gy[m] - f.gy[m])) < 0.1
