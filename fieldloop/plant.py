"""A described plant, ready for design and for the bus: the plant file's description, its
linear model (delays as states, a callable plant linearized at its operating point) and its
wire contract (the DBC and where each plant signal travels).

By default the contract is generated from the plant file (:mod:`protocol.plant_dbc`); a user's
own DBC comes with a binding map (:func:`protocol.bus_contract.contract_from_binding_map`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from cantools.database.can import Database

from design.plant_model import LinearPlant, PlantModelError, load_plant as load_plant_model
from fieldloop.shipped import find_file
from protocol.bus_contract import BusContract, contract_from_binding_map, load_binding_map
from protocol.database import load_database
from protocol.plant_dbc import plant_database
from protocol.plant_file import PlantDescription, PlantSignal

PathLike = str | os.PathLike[str]


@dataclass(frozen=True, eq=False)
class Plant:
    """``desc`` with its linear ``model``, on the bus: ``db`` the DBC, ``contract`` the signal
    of each plant input and output."""

    desc: PlantDescription
    model: LinearPlant
    db: Database
    contract: BusContract

    def signal(self, name: str) -> PlantSignal:
        """The plant input or output called ``name``."""
        for s in self.desc.inputs + self.desc.outputs:
            if s.name == name:
                return s
        raise KeyError(f"{self.desc.name} has no signal {name!r}")


def wire(desc: PlantDescription, dbc: PathLike | None = None, bindings: PathLike | None = None
         ) -> tuple[Database, BusContract]:
    """The generated contract, or the user's DBC with its binding map (both or neither).
    Raises ValueError subclasses naming the offending file field."""
    if (dbc is None) != (bindings is None):
        raise ValueError("a user's DBC needs its binding map and the map its DBC (--dbc with --bindings)")
    if dbc is None:
        return plant_database(desc)
    db = load_database(dbc)
    return db, contract_from_binding_map(db, desc, load_binding_map(bindings))


def load_plant(plant_file: PathLike, dbc: PathLike | None = None, bindings: PathLike | None = None) -> Plant:
    """The plant in a ``fieldloop.plant/2`` file, wired (:func:`wire`); a relative path is
    looked up in the working directory, then among the shipped examples. Raises
    PlantModelError naming the field (a format-1 file, which has no signal ranges, included)."""
    model, desc = load_plant_model(find_file(plant_file))
    if desc is None:
        raise PlantModelError("$.format", "a fieldloop.plant/1 file has no signal ranges or operating point; "
                                          "write it as fieldloop.plant/2 (docs/api.md)")
    return Plant(desc, model, *wire(desc, dbc, bindings))
