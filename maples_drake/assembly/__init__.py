"""Layer 5, from a scenario file to a diagram: the typed scenario schema and its checks
(``scenario``), its translation into block arguments (``arguments``), the controller registry and
plug-in contract (``controller_registry``), the one diagram builder and ``simulate``
(``diagram``) and Meshcat recordings (``recording``). Imports ``base`` through ``systems``."""
