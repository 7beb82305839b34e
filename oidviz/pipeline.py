"""Optimal identification end to end: identify A_cl, extract K̂, invert LQR (paper Fig 2b).

:func:`optimal_identification` composes :func:`oidviz.identify.identify`,
:func:`oidviz.extract.extract_gain` and :func:`oidviz.inverse.inverse_lqr` and keeps
every intermediate result, so a user can see where a chain went wrong.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from oidviz.extract import GainResult, extract_gain
from oidviz.identify import IdentificationResult, Structure, ValidationResult, identify, validate
from oidviz.inverse import InverseLQRResult, inverse_lqr
from oidviz.plants import LinearPlant

if TYPE_CHECKING:
    from collections.abc import Sequence

    from numpy.typing import ArrayLike

__all__ = ["OIDResult", "optimal_identification"]


@dataclass(frozen=True, kw_only=True)
class OIDResult:
    """Every stage of one optimal identification.

    Attributes
    ----------
    plant : LinearPlant
        The open-loop model P̂ the gain was extracted against.
    identification : IdentificationResult
        Closed-loop model ``x' = A_cl x + E r``.
    gain : GainResult
        K̂ by Eq 7 and its residual (Eq 8).
    inverse : InverseLQRResult
        (Q̂, R̂) for K̂ (Eq 9–12), or the reason there are none.
    validation : ValidationResult or None
        Identified model simulated on separate validation data, when given.
    status : str
        ``"optimal"``, ``"approximate"``, ``"infeasible"`` (from the inverse step) or
        ``"failed"`` (identification did not converge); ``reason`` says why.
    """

    plant: LinearPlant
    identification: IdentificationResult
    gain: GainResult
    inverse: InverseLQRResult
    validation: ValidationResult | None
    status: str
    reason: str

    @property
    def K(self) -> np.ndarray:
        """The extracted gain K̂, shape (p, n)."""
        return self.gain.K


def optimal_identification(
    plant: LinearPlant,
    t: ArrayLike | Sequence[ArrayLike],
    x: ArrayLike | Sequence[ArrayLike],
    r: ArrayLike | Sequence[ArrayLike],
    structure: Structure | None = None,
    method: str = "output_error",
    derivative: str = "savgol",
    objective: str = "max_diagonal",
    validation_data: tuple | None = None,
    **identify_kwargs: Any,
) -> OIDResult:
    """Run the OID chain on sampled closed-loop data.

    Parameters
    ----------
    plant : LinearPlant
        Open-loop model P̂ (A, B).
    t : array_like, shape (N,), or list of such arrays (segments)
        Uniform sample times, s.
    x : array_like, shape (N, n), or list
        Measured states, in the units of the plant's state vector.
    r : array_like, shape (N,) or (N, m), or list
        Loop input (the reference of a tracking loop, or the measured inputs), held
        between samples; see :func:`oidviz.identify.identify`.
    structure : Structure, optional
        Free and fixed entries of ``[A_cl | E]``; all free by default.
    method : {"output_error", "equation_error", "discrete"}
        Identification method.
    derivative : {"savgol", "central", "exact"}
        State-derivative estimate for equation error and the output-error start.
    objective : {"max_diagonal", "condition"}
        Inverse-LQR objective (Faruque et al. 2018 Eq 12, or Priess et al. 2015's
        condition number).
    validation_data : tuple (t, x, r), optional
        A different experiment to simulate the identified model against (Fig 12), with
        the shapes of ``t``, ``x`` and ``r`` (one segment).
    **identify_kwargs : Any
        Further keywords of :func:`oidviz.identify.identify` (``xdot``,
        ``savgol_window``, ``estimate_x0``, ``max_nfev``, ``chunk_samples``).

    Returns
    -------
    OIDResult
        The identification, the gain K̂, the inverse-LQR weights (Q̂, R̂), the optional
        validation and an overall ``status``.

    Raises
    ------
    ValueError
        ``plant`` is not a :class:`~oidviz.plants.LinearPlant`, its state count differs
        from the data's, or any stage rejects its input.
    """
    if not isinstance(plant, LinearPlant):
        raise ValueError(f"plant: expected a LinearPlant, got {type(plant).__name__}")
    ident = identify(
        t, x, r, structure=structure, method=method, derivative=derivative, **identify_kwargs
    )
    if ident.A_cl.shape != plant.A.shape:
        raise ValueError(f"plant: has {plant.n} states but the data have {ident.A_cl.shape[0]}")
    gain = extract_gain(plant.A, plant.B, ident.A_cl)
    inv = inverse_lqr(plant.A, plant.B, gain.K, objective=objective)
    val = None
    if validation_data is not None:
        tv, xv, rv = validation_data
        val = validate(ident.A_cl, ident.E, tv, xv, rv)
    if ident.status != "ok":
        status, reason = "failed", ident.reason
    else:
        status, reason = inv.status, inv.reason
    return OIDResult(
        plant=plant,
        identification=ident,
        gain=gain,
        inverse=inv,
        validation=val,
        status=status,
        reason=reason,
    )
