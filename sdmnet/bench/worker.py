"""One measurement of ``sdmnet bench`` in a process of its own: ``python -m sdmnet.bench.worker '<job as JSON>'``.

Each row of the bench is timed in a fresh Python process, and each network's peak memory in one more, so that no
step that ran before (nor the heap it left) weighs on the figures. The job is a :class:`Job`, passed as one JSON
object; the worker prints its figures as one JSON line on stdout, and a bad job is one line on stderr and exit
status 1.

Before torch allocates anything large, the worker sets the C heap's policy for freed memory
(:mod:`sdmnet.bench.heap`), the same for both networks. Under glibc's own policy (``system``) every step faults
the pages of its large tensors in afresh, which costs a network with large transient tensors far more than one
without, so a ratio timed so counts the allocator beside the networks: the bench times under ``keep`` unless
told otherwise, and measures peak memory under ``system``, the policy ``sdmnet train`` runs under.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from dataclasses import dataclass
from typing import Any

from phantom.common.config import from_table, param, validate
from sdmnet.bench.heap import HEAP_POLICIES
from sdmnet.bench.steps import NETWORKS


@dataclass(frozen=True)
class Job:
    """What one worker measures.

    Attributes:
        preset: SDMNet preset (name or TOML path).
        mode: ``train`` or ``infer``.
        precision: ``float32`` or ``bfloat16`` (both networks).
        height, width: image size in px, batch 1.
        steps: timed rounds (one step of each network per round; inference rows run
            :data:`sdmnet.bench.timing.INFER_ROUNDS_PER_STEP` times as many).
        perceptual: ``random`` or ``off`` (SDMNet's perceptual term).
        recompute: SDMNet's activation checkpointing, or ``preset``.
        mirror: how SDMNet's training step matches the right view, or ``preset``.
        psmnet_max_disp: PSMNet's D (0: the preset rig's ``ndisp``).
        threads: torch threads (0: torch's default).
        heap: the C heap's policy for freed memory (:data:`sdmnet.bench.heap.HEAP_POLICIES`).
        part: ``time`` (both networks, interleaved) or ``memory`` (the peak of ``memory_of`` alone).
        memory_of: the network a ``memory`` job runs.
        device: torch device of both networks (``cpu``, ``cuda``, ``cuda:N``).
    """

    preset: str
    mode: str = param(choices=("train", "infer"))
    precision: str = param(choices=("float32", "bfloat16"))
    height: int = param(ge=1)
    width: int = param(ge=1)
    steps: int = param(3, ge=1)
    perceptual: str = param("random", choices=("random", "off"))
    recompute: str = "preset"
    mirror: str = "preset"
    psmnet_max_disp: int = param(0, ge=0)
    threads: int = param(0, ge=0)
    heap: str = param("keep", choices=HEAP_POLICIES)
    part: str = param("time", choices=("time", "memory"))
    memory_of: str = param("sdmnet", choices=NETWORKS)
    device: str = "cpu"

    def __post_init__(self) -> None:
        validate(self)

    def to_json(self) -> str:
        """The job as the worker's one argument."""
        return json.dumps(dataclasses.asdict(self))


def parse_job(text: str) -> Job:
    """The :class:`Job` of the worker's argument; a ValueError (ConfigError for a field) naming the problem."""
    try:
        fields = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"bench job: not JSON ({err})") from None
    if not isinstance(fields, dict):
        raise ValueError(f"bench job: a JSON object of the job's fields, not {type(fields).__name__}")
    required = [f.name for f in dataclasses.fields(Job) if f.default is dataclasses.MISSING]
    if missing := [name for name in required if name not in fields]:
        raise ValueError(f"bench job: missing field(s) {', '.join(missing)}")
    return from_table(Job, fields, source="bench job")  # unknown keys, types and ranges: one ConfigError


def run_job(job: Job) -> dict[str, Any]:
    """Build both networks in this process and measure ``job.part`` of a row: ``time``
    (:func:`sdmnet.bench.timing.interleaved`, then each network's FLOPs per step in one more, untimed step,
    :func:`sdmnet.bench.timing.add_flops`) or ``memory`` (:func:`sdmnet.bench.timing.memory_round` of
    ``job.memory_of`` alone); the figures as one dict."""
    from sdmnet.bench.heap import set_heap_policy

    heap = set_heap_policy(job.heap)  # before torch allocates anything large
    import torch

    from sdmnet.bench.steps import build_steps
    from sdmnet.bench.timing import add_flops, interleaved, memory_round, synchronizer, timed_rounds

    if job.threads > 0:
        torch.set_num_threads(job.threads)
    steps, info = build_steps(
        job.preset,
        job.mode,
        job.precision,
        (job.height, job.width),
        job.perceptual,
        job.recompute,
        job.psmnet_max_disp,
        job.mirror,
        job.device,
    )
    if job.part == "memory":
        return {**info, "heap": heap, job.memory_of: memory_round(steps[job.memory_of], job.device)}
    rounds, sync = timed_rounds(job.steps, job.mode), synchronizer(job.device)
    figures = interleaved(steps, rounds, sync)
    return {**info, "heap": heap, **add_flops(figures, steps, sync)}  # counted after the timed rounds


def measure(job: Job) -> dict[str, Any]:
    """Run :func:`run_job` in a fresh Python process and return its dict; a RuntimeError with the worker's last
    line of stderr when it fails."""
    cmd = [sys.executable, "-m", "sdmnet.bench.worker", job.to_json()]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"bench worker {job.preset}/{job.mode} failed: {tail}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv: list[str]) -> int:
    """The worker's entry: one JSON job in ``argv``, its figures as one JSON line on stdout."""
    if len(argv) != 1:
        print(f"usage: python -m sdmnet.bench.worker '<job as JSON>' (got {len(argv)} arguments)", file=sys.stderr)
        return 1
    try:
        job = parse_job(argv[0])
    except ValueError as err:
        print(err, file=sys.stderr)
        return 1
    print(json.dumps(run_job(job)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
