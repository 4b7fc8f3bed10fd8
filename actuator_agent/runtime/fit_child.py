"""A set's model fit in a child process with numba kernels, for a host that runs without.

A host on the interpreted kernel engine (:mod:`actuator_agent._jit`) tracks its sets fine,
but a fit simulates whole records many times, which needs compiled kernels. So the fit (and
the validation against the run just recorded) runs in a spawned child that chooses the numba
engine before it imports any kernel: the arguments cross as pickled bytes, unpickled only
after that choice. The host process itself never loads numba or scipy.
"""

from __future__ import annotations

import multiprocessing
import pickle
from typing import Any


def _child(payload: bytes) -> bytes:
    from actuator_agent import _jit

    _jit.use_engine("numba")
    exp, icfg, out_dir, prov, current, max_nrmse = pickle.loads(payload)
    return pickle.dumps(fit_validate_save(exp, icfg, out_dir, prov, current, max_nrmse))


def fit_validate_save(
    exp: Any, icfg: Any, out_dir: Any, prov: dict, current: Any, max_nrmse: float
) -> tuple[Any, str, str, dict]:
    """Fit and store the model, validate it on the run (``node.validate_model``), save it
    with the verdict in its provenance; returns (model, path, summary, verdict)."""
    from actuator_agent.runtime.channel_identify import fit_and_store
    from actuator_agent.runtime.node import validate_model

    model, path, summary = fit_and_store(exp, icfg, out_dir, prov)
    verdict = validate_model(model, current, exp, max_nrmse)
    model.provenance = {**(model.provenance or {}), "validation": verdict}
    model.save(path)
    return model, path, summary, verdict


def fit_in_child(
    exp: Any, icfg: Any, out_dir: Any, prov: dict, current: Any, max_nrmse: float
) -> tuple[Any, str, str, dict]:
    """:func:`fit_validate_save` in a spawned child on the numba engine (module doc);
    its exceptions are raised here."""
    payload = pickle.dumps((exp, icfg, out_dir, prov, current, max_nrmse))
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pickle.loads(pool.apply(_child, (payload,)))
