"""Robots the runtime drives: the interface, a real-time MuJoCo simulation, and a replayer."""
