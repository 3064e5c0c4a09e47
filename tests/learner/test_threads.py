"""A deep learner holds numpy's BLAS pool to its torch_threads, as it does torch's: a pool of a
thread per core, spinning against another run's on a shared machine, made GEM's projection about
five times slower, and the thread count can change a result's summation order."""

from __future__ import annotations

import torch
from threadpoolctl import threadpool_info, threadpool_limits

from services.learner.agents import make_agent
from tests.learner.helpers import small_preset


def _blas_threads() -> set[int]:
    return {int(p["num_threads"]) for p in threadpool_info() if p["user_api"] == "blas"}


def test_the_agent_limits_the_blas_pool_to_its_threads() -> None:
    before = torch.get_num_threads()
    with threadpool_limits(limits=2, user_api="blas"):  # as a fresh process on 2 cores has it
        assert _blas_threads() <= {2}
        make_agent(small_preset("dqn-gem"), seed=1)
        assert _blas_threads() == {1}
    torch.set_num_threads(before)
