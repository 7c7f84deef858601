"""Controller design, as a library: the PID gain search, the LQR design, the filtered PID
and LQG for sensor noise, the envs they are designed and evaluated in, and the one loader
of the committed controllers. The jobs (ballbeam_mjx/experiments/) compose these pieces
and write the files; nothing here writes a table or a figure."""
