"""The protocols a radio node speaks, as pure state machines (time is passed in).

``frames`` is the air's wire format; ``packets`` the routed layer inside DATA frames;
``routing`` OLSR-style link state; ``transfer`` and ``sharing`` move pictures; ``middleware``
schedules a radio's transmissions; ``traffic`` is background load.
"""
