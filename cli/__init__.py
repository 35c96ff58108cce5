"""The command-line tools (installed as ``impep.cli``): ``impep-calibrate`` and ``impep-run``."""
