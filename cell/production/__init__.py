"""Production operation: the PackML machine, the job and result store, the service that
runs jobs of parts, and the OPC UA server a PLC drives it through."""
