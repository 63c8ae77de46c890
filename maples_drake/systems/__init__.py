"""Drake LeafSystems: thin adapters over the pure math in :mod:`maples_drake`."""
