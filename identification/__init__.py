"""System identification of the robot's mass, inertias and friction (docs/design.md §6).

Typical use (what ``mwmr identify LOG.csv --out FILE`` does)::

    from identification.identify import identify, format_table, result_json
    result = identify("runs/excite/log.csv", fix={"Jw": 0.005})
    print(format_table(result))
    result.params()                      # the identified RobotParams
    result_json(result)                  # the report as plain data

Modules: ``data`` (reading and checking a log), ``derivatives`` (Savitzky-Golay
derivatives, yaw-disturbance estimate), ``regression`` (linear least squares on the
projected equations), ``output_error`` (refinement by simulation), ``residuals`` (residual
analysis and the verdict ``model_adequate``), ``validate`` (NRMSE on held-out data), ``bag``
(logs from ROS 2 bags), ``identify`` (the pipeline and its report). The files are written by
``mwmr.identify``.
"""
