"""The plant model library (pure numpy/scipy; never imports rclpy).

Kruppa et al. 2015, Sec. 3: parameters, cavity/LLRF physics, the nonlinear plant, exact
delays, trim and simulation. See docs/model.md for the equation -> function map.
"""
from rfgun_ros.model.parameters import PlantParams, load_plant_params, load_nominal, dump_plant_params
from rfgun_ros.model.plant import GunPlant
from rfgun_ros.model.trim import OperatingPoint, trim
from rfgun_ros.model.simulate import Simulator, SimResult, simulate

__all__ = ["PlantParams", "load_plant_params", "load_nominal", "dump_plant_params", "GunPlant",
           "OperatingPoint", "trim", "Simulator", "SimResult", "simulate"]
