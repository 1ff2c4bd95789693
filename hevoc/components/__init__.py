"""Powertrain components, each written once as CasADi expressions."""

from .battery import Battery
from .engine import AffineFit, FuelMapEngine, WillansEngine, affine_fit
from .genset import AffineGenset, ShaftGenset
from .ultracapacitor import Ultracapacitor
from .vehicle import Traction, Vehicle

__all__ = ["Battery", "Ultracapacitor", "AffineGenset", "ShaftGenset", "WillansEngine", "FuelMapEngine",
           "AffineFit", "affine_fit", "Vehicle", "Traction"]
