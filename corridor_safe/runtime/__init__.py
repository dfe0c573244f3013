"""The on-board floor: ``SafePolicy`` (validation, actors, shield), the ONNX actor, evaluation, benches and
rendering.  Needs numpy, onnxruntime and osqp only; never torch."""
