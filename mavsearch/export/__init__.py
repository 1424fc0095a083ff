"""Run outputs and surveys as other tools' files: QGroundControl .plan, QGC WPL 110
(MAVProxy ``wp load``), KML (Google Earth) and GeoJSON.

:mod:`~mavsearch.export.run` reads an output directory, :mod:`~mavsearch.export.route`
turns a path into mission items (the fly driver's own waypoint items),
:mod:`~mavsearch.export.qgc`, :mod:`~mavsearch.export.kml_file` and
:mod:`~mavsearch.export.geojson_file` write the files.
"""
