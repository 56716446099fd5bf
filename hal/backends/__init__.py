"""Built-in HAL backends that live inside ``hal`` (each registers itself on import).

``hal.registry`` imports ``hal.backends.<name>`` lazily when asked for a name it does not know yet.
"""
