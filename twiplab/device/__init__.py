"""The simulated STM32 (``twiplab simdevice``, ``transport: sim``)."""
