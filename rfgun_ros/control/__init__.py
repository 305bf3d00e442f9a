"""Controller math (pure numpy/scipy/osqp; never imports rclpy): PID, linearization, MPC, observers."""
