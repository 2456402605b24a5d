"""How many times does ``magicgnn train`` come back to a file it has already left before its
first rollout? A measure of how tangled the set-up path is (issue 44's "returns to a file
already left").

Runs ``magicgnn train`` in-process under ``sys.setprofile``, keeps the frames of the installed
package that are at most ``--depth`` package frames deep (counting from ``cli.main``), and
follows where execution is after each call and return. Consecutive events in one file are one
*stay*; a stay in a file visited before is a *return*. Tracing stops at the first call into the
rollout code, so only set-up is counted.

    python -m benchmarks.trace_train_setup --depth 4
"""
import argparse
import os
import sys
import tempfile

import magicgnn
from magicgnn import cli

PACKAGE = os.path.dirname(os.path.abspath(magicgnn.__file__))


class _Stop(Exception):
    pass


def trace(depth: int, argv: list) -> list:
    """The files of the stays, in order (paths relative to the package)."""
    events = []

    def package_depth(frame):
        n = 0
        while frame is not None:
            n += frame.f_code.co_filename.startswith(PACKAGE)
            frame = frame.f_back
        return n

    def profile(frame, event, arg):
        if event not in ("call", "return"):
            return
        path = frame.f_code.co_filename
        if not path.startswith(PACKAGE) or frame.f_code.co_name.startswith("<"):
            return  # imports (<module>) and comprehensions are not steps of the set-up
        rel = os.path.relpath(path, PACKAGE)
        if event == "call" and rel == os.path.join("rl", "rollout.py") and frame.f_code.co_name == "collect":
            raise _Stop
        d = package_depth(frame)
        if event == "call" and d <= depth:
            events.append(rel)
        elif event == "return" and d - 1 >= 1 and d <= depth:
            caller = frame.f_back
            while caller is not None and not caller.f_code.co_filename.startswith(PACKAGE):
                caller = caller.f_back
            if caller is not None:
                events.append(os.path.relpath(caller.f_code.co_filename, PACKAGE))

    sys.setprofile(profile)
    try:
        cli.main(argv)
    except _Stop:
        pass
    finally:
        sys.setprofile(None)
    stays = [f for i, f in enumerate(events) if i == 0 or events[i - 1] != f]
    return stays


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--depth", type=int, default=4, help="package frames followed (cli.main is 1)")
    parser.add_argument("--show", action="store_true", help="print the stays in order")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        argv = ["train", "--preset", "pp5", "--num-envs", "4", "--total-steps", "160", "--no-progress",
                "--run-dir", os.path.join(tmp, "run"), "--set", "tensorboard=false"]
        stays = trace(args.depth, argv)
    seen, returns = set(), 0
    for f in stays:
        returns += f in seen
        seen.add(f)
    if args.show:
        print(" -> ".join(stays))
    print(f"| depth | stays | files | returns to a file already left |\n|---|---|---|---|\n"
          f"| {args.depth} | {len(stays)} | {len(seen)} | {returns} |")


if __name__ == "__main__":
    main()
