"""`mlfst monitor`: live flight state and 3-s trajectory from streaming telemetry.

The package's modules, each importing only those above it:
- `backends`: the network on torch or onnxruntime, from a checkpoint, an .onnx or MLflow;
- `rows`: CSV fields to checked telemetry rows;
- `buffers`: a fleet's state as rows of arrays, advanced in rounds;
- `records`: the records as dicts and JSON lines;
- `fleet`: `Monitor`, the streaming preparation and batched prediction;
- `stream`: stream I/O (a CSV or log stream through `Monitor`, `open_monitor`, `Source`);
- `mavlink`: a live MAVLink link's vehicles as drones (`--mavlink`), rows as their tlog's;
- `entry`: `mlfst monitor`'s CLI entry (`monitor_main`), over `stream` or `mavlink`.

The per-step physics (kinematics), the time grid and the position rules (validate) are those of
the offline pipeline, called rather than copied.
"""
