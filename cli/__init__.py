"""Command-line front end of uvms_opt (installed as ``uvms_opt.cli``; console script ``uvms-opt``)."""
