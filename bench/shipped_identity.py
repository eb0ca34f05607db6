"""The shipped weights' identities (``plugins/estimator/weights/<model>.json``): the simulated
GelSight Mini they were trained for, measured on 50 sphere presses no shipped model was
trained on (seed 101), so the domain gate knows the shipped models' frames as it knows a
calibration's. Run ``python -m bench.shipped_identity`` after retraining a shipped model.
"""

from __future__ import annotations

from cell import __version__
from plugins.estimator.calibration import sphere_presses
from plugins.estimator.folder_calibration import simulated_identity
from plugins.estimator.gradient_models import WEIGHTS_DIR, load_model
from plugins.estimator.settings import GRADIENT_MODELS

#: presses and seed of the measurement (never a training seed of the shipped weights)
PRESSES, SEED = 50, 101


def main() -> None:
    frames, background = sphere_presses(PRESSES, SEED)
    for model in GRADIENT_MODELS:
        weights = WEIGHTS_DIR / f"{model}.npz"
        identity = simulated_identity(model, load_model(model, weights), frames, background,
                                      None, f"seed {SEED}")  # fmt: skip
        identity.software = f"touch2insert {__version__}"
        print(f"wrote {identity.write(weights)}")


if __name__ == "__main__":
    main()
