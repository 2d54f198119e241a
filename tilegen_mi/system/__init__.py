"""The machine the package runs on: CPU capability and the precision chosen for it (:mod:`.cpu`)."""
