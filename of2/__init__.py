"""of2: the OF² tracking controller against a simulated Baxter arm, over Zenoh.

The package holds what the three services share: wire constants, the codec and
its schema validation, Zenoh session set-up, robot facts, metrics and the CLI.
"""

__version__ = "0.1.0"
