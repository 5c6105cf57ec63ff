# SPDX-License-Identifier: GPL-3.0-or-later
"""dvf-geo QGIS plugin: Processing algorithms that run the dvfgeo command line."""


def classFactory(iface):
    from .plugin import DvfGeoPlugin
    return DvfGeoPlugin(iface)
