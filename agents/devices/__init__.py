"""The device agents: robot and camera behind Zenoh, the planning worker, real-time threads, serving."""
