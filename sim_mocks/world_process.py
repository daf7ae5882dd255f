"""The world process: ``python -m sim_mocks.world_process`` (the simulated robot starts it)."""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from celebi.errors import ConfigError
from sim_mocks.config import WorldConfig
from sim_mocks.world import WorldServer


def main(argv: list[str] | None = None) -> None:
    # --- Command line argument parsing ---
    parser = argparse.ArgumentParser(description="The simulated soil world (started by the simulated robot).")
    parser.add_argument("--config-json", required=True, help="WorldConfig as JSON")
    parser.add_argument("--tool-pose", required=True, help="initial container_T_tool, 4x4 JSON")
    args = parser.parse_args(argv)
    parent = os.getppid()  # now, before the kernels compile: the robot may be gone by the time they are
    try:
        config = WorldConfig.model_validate_json(args.config_json)
        os.nice(max(0, config.nice - os.nice(0)))  # the configured niceness, or the parent's if higher
        WorldServer(config, np.array(json.loads(args.tool_pose))).serve(parent)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
