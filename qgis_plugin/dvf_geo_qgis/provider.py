# SPDX-License-Identifier: GPL-3.0-or-later
"""The dvf-geo Processing provider (id ``dvfgeo``)."""

from pathlib import Path

from qgis.core import QgsProcessingProvider
from qgis.PyQt.QtGui import QIcon

from .algorithms import ALGORITHMS
from .runner import SETTING_EXECUTABLE

ICON = str(Path(__file__).resolve().parent / "icon.svg")


class DvfGeoProvider(QgsProcessingProvider):
    def id(self):
        return "dvfgeo"

    def name(self):
        return "dvf-geo"

    def longName(self):
        return "dvf-geo: dense 3D displacement fields from two epochs of laser scans"

    def icon(self):
        return QIcon(ICON)

    def svgIconPath(self):
        return ICON

    def load(self):
        try:
            from processing.core.ProcessingConfig import ProcessingConfig, Setting
            ProcessingConfig.settingIcons[self.name()] = self.icon()
            ProcessingConfig.addSetting(Setting(
                self.name(), SETTING_EXECUTABLE,
                "dvfgeo executable (empty: PATH, else the repository's .venv)", "",
                valuetype=Setting.FILE))
            ProcessingConfig.readSettings()
        except ImportError:  # Processing plugin not available: PATH / venv lookup only
            pass
        self.refreshAlgorithms()
        return True

    def unload(self):
        try:
            from processing.core.ProcessingConfig import ProcessingConfig
            ProcessingConfig.removeSetting(SETTING_EXECUTABLE)
        except (ImportError, KeyError):
            pass

    def loadAlgorithms(self):
        for alg in ALGORITHMS:
            self.addAlgorithm(alg())
