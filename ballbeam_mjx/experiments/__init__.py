"""The jobs that produce the paper's tables and figures, each a composition of the library
(ballbeam_mjx/*.py, the controller design in ballbeam_mjx/design/): training, the PID
search's and the LQR design's rows, the ablations, the robustness suite, Table V, the
benchmark and the report. No library module imports them (tests/test_architecture.py);
the command line (cli.py) picks each job's preset from presets.py and runs it."""
