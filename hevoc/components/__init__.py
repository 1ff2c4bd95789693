"""Powertrain components, each written once as CasADi expressions."""

from .battery import Battery
from .genset import AffineGenset
from .vehicle import Traction, Vehicle

__all__ = ["Battery", "AffineGenset", "Vehicle", "Traction"]
