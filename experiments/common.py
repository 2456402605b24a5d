"""What the experiment scripts share: where run folders go, what the paper reports per
environment, and a description of the machine a run is on (measured, not written in)."""
from __future__ import annotations

import os
import platform

RUNS = os.path.abspath(os.environ.get("MAGICGNN_RUNS", "runs"))
"""Root of the run folders: ``$MAGICGNN_RUNS``, default ``runs/`` of the working directory
(ignored by git), as an absolute path (the scripts start trainings in the repository root)."""

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# what the paper reports per environment (Tables 1-3): steps taken for Predator-Prey, success
# for the others
METRIC = {"predator_prey": "charts/steps_taken", "traffic_junction": "charts/success",
          "soccer": "charts/success"}


def metric_of(env: str) -> str:
    """The metric the paper reports for the environment named ``env`` (a preset name)."""
    for prefix, metric in METRIC.items():
        if env.startswith(prefix):
            return metric
    return "charts/success"


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _memory_gib() -> float:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return float("nan")


def machine_description() -> dict:
    """The machine as measured now: CPU model, cores, memory, OS, Python, torch threads, and
    the 1-minute load average (how busy the cores were when the run started)."""
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return {"cpu": _cpu_model(), "cores": os.cpu_count(), "memory_gib": round(_memory_gib(), 1),
            "os": f"{platform.system()} {platform.release()}", "python": platform.python_version(),
            "load_1min": round(load, 2)}
