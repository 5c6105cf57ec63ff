# SPDX-License-Identifier: GPL-3.0-or-later
"""The QGIS plugin: registers the Processing provider, adds a toolbar button and a menu entry."""

from qgis.core import QgsApplication
from qgis.PyQt.QtGui import QIcon

try:  # Qt6 builds
    from qgis.PyQt.QtGui import QAction
except ImportError:  # Qt5 (QGIS 3.22)
    from qgis.PyQt.QtWidgets import QAction

from .provider import ICON, DvfGeoProvider

MENU = "&dvf-geo"


class DvfGeoPlugin:
    def __init__(self, iface):
        self.iface = iface
        self.provider = None
        self.action = None

    def initProcessing(self):
        if self.provider is None:
            self.provider = DvfGeoProvider()
            QgsApplication.processingRegistry().addProvider(self.provider)

    def initGui(self):
        self.initProcessing()
        parent = self.iface.mainWindow() if self.iface is not None else None
        self.action = QAction(QIcon(ICON), "Estimate displacement field (dvf-geo)...", parent)
        self.action.setObjectName("dvfGeoEstimate")
        self.action.triggered.connect(self.run)
        if self.iface is not None:
            self.iface.addToolBarIcon(self.action)
            self.iface.addPluginToMenu(MENU, self.action)

    def unload(self):
        if self.action is not None:
            if self.iface is not None:
                self.iface.removePluginMenu(MENU, self.action)
                self.iface.removeToolBarIcon(self.action)
            self.action.deleteLater()
            self.action = None
        if self.provider is not None:
            QgsApplication.processingRegistry().removeProvider(self.provider)
            self.provider = None

    def run(self):
        import processing
        processing.execAlgorithmDialog("dvfgeo:estimate", {})
