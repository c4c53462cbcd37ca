# phctl's public API, listed once: ``phctl/__init__.py`` loads each name on first use
# (lazy_loader reads this file), so that ``import phctl`` and the store's commands do not
# import JAX. The workflows (one function per command) are ``phctl.workflows``.

from . import workflows as workflows
from ._runtime.stored import clear_caches as clear_caches
from ._version import __version__ as __version__
from .bound import composite_error_bound as composite_error_bound

# Control: MPC through a model's RK4 rollout, damping injection, the closed loop against a plant
from .control import Objective as Objective
from .control import closed_loop as closed_loop
from .control import damping_input as damping_input
from .control import mpc_step as mpc_step
from .coupling import estimate_coupling as estimate_coupling
from .coupling import fit_gains as fit_gains
from .coupling import fit_state_coupling as fit_state_coupling

# Data, and the files and store at the edges
from .data import Trajectories as Trajectories
from .data import sample_transitions as sample_transitions

# Ensembles: members stacked and predicted in one program, their band and its calibration
from .ensemble import Ensemble as Ensemble
from .ensemble import calibration_scales as calibration_scales
from .ensemble import ensemble_metrics as ensemble_metrics
from .ensemble import predict_members as predict_members
from .ensemble import stack_members as stack_members

# Errors (each with its exit code) and the reporter workflows tell what happens
from .errors import PhctlError as PhctlError

# Integration, simulation and metrics
from .integrate import rk4_rollout as rk4_rollout
from .integrate import rk4_step as rk4_step
from .io.hdf5 import read_trajectories as read_trajectories
from .io.hdf5 import write_trajectories as write_trajectories
from .io.models import load_model as load_model
from .io.store import Store as Store
from .metrics import evaluate as evaluate
from .metrics import identity_one_step_error as identity_one_step_error
from .metrics import max_power_violation as max_power_violation
from .metrics import one_step_error as one_step_error
from .metrics import predict_trajectories as predict_trajectories
from .metrics import rollout_error as rollout_error

# Learned models
from .models import PHNN as PHNN
from .models import PHNNConfig as PHNNConfig
from .models import StateCoupling as StateCoupling
from .models import Units as Units
from .models import canonical_structure as canonical_structure
from .models import check_model as check_model
from .report import PhctlWarning as PhctlWarning
from .report import Reporter as Reporter
from .simulation import simulate_system as simulate_system
from .simulation import sine_controls as sine_controls

# True systems: kinds of parts, composites and the composition matrix C
from .systems import KINDS as KINDS
from .systems import RLC as RLC
from .systems import AbstractPart as AbstractPart
from .systems import AbstractPortHamiltonian as AbstractPortHamiltonian
from .systems import Composite as Composite
from .systems import DCMotor as DCMotor
from .systems import Duffing as Duffing
from .systems import Pendulum as Pendulum
from .systems import SparseCoupling as SparseCoupling
from .systems import Spring as Spring
from .systems import SpringMassDamper as SpringMassDamper
from .systems import assemble as assemble
from .systems import chain_coupling as chain_coupling
from .systems import check_coupling as check_coupling
from .systems import parse_subsystem as parse_subsystem

# Training a part, and fitting the coupling of a composite
from .training import Checkpoints as Checkpoints
from .training import FitResult as FitResult
from .training import Monitor as Monitor
from .training import TrainOptions as TrainOptions
from .training import Windows as Windows
from .training import fit as fit
from .training import fit_ensemble as fit_ensemble
from .training import init_model as init_model
from .training import make_windows as make_windows
from .training import refine as refine
