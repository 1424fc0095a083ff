"""The bundled scenarios (``*.toml``), shipped inside the package as ``mavsearch.missions``.

A bare scenario name such as ``demo`` resolves to one of them
(:func:`mavsearch.scenario.find_scenario`); ``mavsearch missions`` lists them.
"""
