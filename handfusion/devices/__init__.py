"""Live sources: devices and their emulators, each handing on timestamped samples (:mod:`.samples`)."""
