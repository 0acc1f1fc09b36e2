"""System identification of the robot's mass, inertias and friction (DESIGN.md section 6).

Typical use (what ``mwmr identify LOG.csv --out FILE`` does)::

    from identification.identify import identify, write_results, format_table
    result = identify("runs/excite/log.csv", fix={"Jw": 0.005})
    print(format_table(result))
    write_results(result, Path("runs/excite/params.json"))   # + params.toml + plot

Modules: ``data`` (reading and checking a log), ``derivatives`` (Savitzky-Golay
derivatives, yaw-disturbance estimate), ``regression`` (linear least squares on the
projected equations), ``output_error`` (refinement by simulation), ``validate`` (NRMSE on
held-out data), ``identify`` (the pipeline and its result files).
"""
