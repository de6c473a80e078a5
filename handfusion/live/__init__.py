"""Running the system: sources into recordings, the tracker and the sinks (``record``, ``track``, ``replay``)."""
