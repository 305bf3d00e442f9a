"""Parameter estimation from recorded data (Kruppa et al. 2015, Sec. 4).

* :mod:`.dataset` -- bags (and CSV archive exports, :mod:`.csv_import`) -> aligned arrays.
* :mod:`.models` -- batched simulators of the gun part, the circuit part and the closed circuit.
* :mod:`.fit` -- bounded, scaled output-error least squares with Jacobian confidence intervals.
* :mod:`.componentwise` (Sec. 4.1), :mod:`.overall` (Sec. 4.2), :mod:`.metrics` (NRMSE fit %),
  :mod:`.plots` (Figs. 8-12), :mod:`.generate` (FLASH-like data sets), :mod:`.cli`.

Pure modules (no rclpy); the bag *writing* helpers build ROS message objects (message packages
of the ament index) and encode them with ``mcap_ros2`` (deterministic bytes).
"""
