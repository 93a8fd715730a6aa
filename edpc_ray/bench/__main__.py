"""``python -m edpc_ray.bench env|learner|train|population [args]``: dispatch to ``edpc_ray.bench.<name>``."""

from __future__ import annotations

import importlib
import sys

from edpc_ray.bench import SUBCOMMANDS
from edpc_ray.process import prepare_process

USAGE = f"usage: python -m edpc_ray.bench {{{'|'.join(SUBCOMMANDS)}}} [args]  (each takes --help)"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"unknown benchmark {name!r}; choose one of {list(SUBCOMMANDS)}\n{USAGE}", file=sys.stderr)
        return 2
    prepare_process("cpu")  # the benches time CPU updates with the allocator the actors run with
    module_name = f"edpc_ray.bench.{name}"
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name != module_name:  # the module exists but something it imports does not
            raise
        missing = f"{module_name} (edpc_ray/bench/{name}.py) is missing"
        print(f"benchmark {name!r} is not implemented yet: {missing}", file=sys.stderr)
        return 2
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
