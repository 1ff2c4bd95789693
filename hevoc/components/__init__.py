"""Powertrain components, each written once as CasADi expressions."""

from .battery import Battery
from .driveline import FinalDrive, Gearbox, RoadLoad, TorqueCoupler
from .electric_machine import MapMachine, PowerElectronics
from .engine import AffineFit, FuelMapEngine, WillansEngine, affine_fit
from .genset import AffineGenset, ShaftGenset
from .lookup import Table1D, Table2D
from .map_engine import TorqueMapEngine
from .tabulated_battery import TabulatedBattery
from .ultracapacitor import Ultracapacitor
from .vehicle import Traction, Vehicle

__all__ = ["Battery", "Ultracapacitor", "AffineGenset", "ShaftGenset", "WillansEngine", "FuelMapEngine",
           "AffineFit", "affine_fit", "Vehicle", "Traction", "Table1D", "Table2D", "TorqueMapEngine", "MapMachine",
           "PowerElectronics", "RoadLoad", "FinalDrive", "Gearbox", "TorqueCoupler", "TabulatedBattery"]
