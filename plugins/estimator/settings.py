"""The touch2insert estimator's parameters, apart from its run-time pipeline: a cell config
is validated against :class:`Touch2InsertParams` without importing torch (the
``touch2insert.params`` entry point names it; the plugin class declares the same model)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, StrictBool, model_validator

from cell.params import FiniteNonNegative, FinitePositive, PluginParams

#: the gradient models that ship (plugins/estimator/gradient_models.py maps them to classes)
GRADIENT_MODELS = ("lut", "mlp", "cnn")
#: the models whose arithmetic was measured in bfloat16 (docs/benchmarks.md)
BFLOAT16_MODELS = frozenset({"cnn"})
#: the CNN's arithmetic (plugins/estimator/cnn_inference.py)
PRECISIONS = ("float32", "bfloat16")
THRESHOLDS = ("plateau", "fixed")
#: the Poisson divergence's border stencils (plugins/estimator/poisson.py's BORDERS, kept
#: here so that parsing params imports no numerics), and ``auto``: chosen per recipe
POISSON_BORDERS = ("one-sided", "adjoint")
POISSON_BORDER_CHOICES = ("auto", *POISSON_BORDERS)


class Touch2InsertParams(PluginParams):
    """The estimator's settings; the defaults are what every benchmark ran with."""

    gradient_model: Literal[GRADIENT_MODELS] = "cnn"  # type: ignore[valid-type]  # gradient_models
    weights: str | None = None  # a weights file instead of the shipped one
    #: a sensor's calibration (``cell calibrate --from``): its weights file, whose identity
    #: (``.json`` beside it) names the model (``gradient_model`` need not be given; if it is,
    #: it must agree); instead of ``weights``
    calibration: str | None = None
    #: refuse frames unlike those the model was calibrated on (plugins/estimator/domain_gate.py;
    #: needs the weights' identity, which the shipped weights and every calibration have)
    domain_gate: StrictBool = True
    illumination_correction: StrictBool = True  # match each frame's channels to the background
    #: render and compare (plugins/estimator/synthesis.py): the touch the drawing predicts at
    #: the estimate, rendered by the simulated Mini and estimated again, shows the pipeline's
    #: own displacement there, which is taken off; only where that model reproduces the
    #: sensor's no-contact frame
    render_correction: StrictBool = True
    #: the Poisson divergence at the view's border (plugins/estimator/poisson.py): one-sided
    #: (what the shipped CNN was trained with), adjoint (keeps a wall the edge cuts), or auto:
    #: adjoint for a part that is not round whose cut opening is placed by its outline
    poisson_border: Literal[POISSON_BORDER_CHOICES] = "auto"  # type: ignore[valid-type]
    #: cores to use: with two or more, peg and hole are reconstructed side by side, each with
    #: half of them as torch intra-op threads (faster than one frame on two threads)
    threads: int = Field(2, ge=1)
    precision: Literal[PRECISIONS] = "float32"  # type: ignore[valid-type]
    ambiguity_margin: Annotated[FiniteNonNegative, Field(lt=1.0)] = 0.03
    #: a forbidden-turn rival within this margin (inlier ratio) of the winner is measured where
    #: the two disagree, even beyond ``ambiguity_margin``: the ratio is scored on the same hole
    #: cloud, which loses an opening's features near the view's edge, so a lead of a few
    #: percent may rest on the landing, not the feature; a rival the measurement cannot rule
    #: out makes the estimate ambiguous. Not below ``ambiguity_margin``.
    measure_margin: Annotated[FiniteNonNegative, Field(lt=1.0)] = 0.1
    subsample_mm: FinitePositive = 0.12
    #: Gaussian width (mm) of the reference surface that removes integration drift (see
    #: filtering.masked_level); None = the paper's global levels
    level_sigma_mm: FinitePositive | None = 2.0
    threshold: Literal[THRESHOLDS] = "plateau"  # type: ignore[valid-type]
    plateau_fraction: Annotated[FinitePositive, Field(lt=1.0)] = 0.6
    plateau_radius_mm: FinitePositive = 0.8
    height_floor_mm: FiniteNonNegative = 0.1

    @model_validator(mode="after")
    def _measure_margin_covers_the_ambiguity_margin(self) -> Touch2InsertParams:
        if self.measure_margin < self.ambiguity_margin:
            raise ValueError(
                f"measure_margin {self.measure_margin:g} is below ambiguity_margin "
                f"{self.ambiguity_margin:g}: a rival that makes the estimate ambiguous must be "
                "measured"
            )
        return self

    @model_validator(mode="after")
    def _calibration_names_its_model(self) -> Touch2InsertParams:
        if self.calibration is None:
            return self
        from pathlib import Path

        from cell.calibration import read_identity

        if self.weights is not None:
            raise ValueError("give calibration or weights, not both")
        if not Path(self.calibration).is_file():
            raise ValueError(f"calibration {self.calibration}: no such weights file")
        try:
            identity = read_identity(Path(self.calibration))
        except Exception as exc:  # CalibrationError: the file and the fault
            raise ValueError(str(exc)) from exc
        if "gradient_model" in self.model_fields_set and self.gradient_model != identity.model:
            raise ValueError(
                f"gradient_model {self.gradient_model!r} but the calibration is a "
                f"{identity.model!r} model"
            )
        if self.precision == "bfloat16" and identity.model not in BFLOAT16_MODELS:
            raise ValueError(f"precision bfloat16 is not for the calibration's {identity.model!r}")
        return self

    @model_validator(mode="after")
    def _bfloat16_only_where_it_was_measured(self) -> Touch2InsertParams:
        if (self.precision == "bfloat16" and self.gradient_model not in BFLOAT16_MODELS
                and self.calibration is None):  # fmt: skip
            raise ValueError(
                f"precision bfloat16 is for {sorted(BFLOAT16_MODELS)}, not {self.gradient_model!r}"
            )
        return self
