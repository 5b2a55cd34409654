"""On the target: the Cortex-M4 cross build (:mod:`.cross`) and the emulated
processor-in-the-loop check (:mod:`.pil`)."""
