"""Upper layer of the scheme: the leader, the digraph and the distributed adaptive observer.

Holds the leader (2), the digraph and the observer (3)(4) as named CasADi Functions; may
import only the base modules.
"""

from .graph import Digraph
from .leader import leader_function, leader_state
from .observer import (
    MESSAGE_SIZE,
    leader_message,
    observer_function,
    observer_matrix_rhs,
    observer_state_rhs,
    observer_state_second_derivative,
)

__all__ = [
    "Digraph",
    "leader_function",
    "leader_state",
    "MESSAGE_SIZE",
    "leader_message",
    "observer_function",
    "observer_state_rhs",
    "observer_matrix_rhs",
    "observer_state_second_derivative",
]
