"""`python -m rig.service.tethered PARENT_PID ARGS...`: `rig ARGS...` that ends when the service does.

The service's health checks (`rig bus scan`, `rig commission CONFIG sensors`) are short commands, but a
service killed during one must not leave it on the bus: at the next start it would be a second master.
PR_SET_PDEATHSIG turns the service's death into a SIGTERM, which the commands take as their stop request.
"""

from __future__ import annotations

import sys

from rig.service.child import die_with_parent


def main() -> None:
    die_with_parent(int(sys.argv[1]))
    sys.argv = ["rig", *sys.argv[2:]]
    from rig.cli import console_main

    console_main()


if __name__ == "__main__":
    main()
