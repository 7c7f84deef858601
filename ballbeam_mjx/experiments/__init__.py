"""The experiments that produce the paper's tables and figures, built on the library
(ballbeam_mjx/*.py): the training job, the PID search, the LQR design, the ablations, the
robustness suite, the benchmark and the report. Presets for all of them: presets.py."""
