"""What a person sees of a run: the live dashboard (`telemetry`) and the figures of a run folder (`plots`).
The run folder itself is written by `p3dx_hil.record`."""
