"""Get and set a running node's parameters through the standard services (rcl_interfaces
`/<node>/get_parameters`, `/<node>/set_parameters`): what `ros2 param get/set` does, for
machines without the `ros2` command line (`ktc param`, `ktc switch`).

    >>> set_parameter("inner_loop", "compensator", "ET")          # doctest: +SKIP
    SetParametersResult(successful=True, reason='')
"""

from __future__ import annotations

import os
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters
from rclpy.context import Context
from rclpy.parameter import Parameter, parameter_value_to_python

from ..core.errors import KtcError
from ..system.dds import choose_transport


class ParamError(KtcError, RuntimeError):
    """The node or its parameter service did not answer, or the parameter is not set."""


class ParamClient:
    """A short-lived node of its own (own context) that calls other nodes' services."""

    def __init__(self, domain_id: int | None = None, name: str = "ktc_param_client") -> None:
        choose_transport(os.environ)  # the nodes' transport (before the first participant)
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context,
                                      start_parameter_services=False)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._clients: dict[tuple[str, str], Any] = {}

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> ParamClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _call(self, srv_type, node: str, service: str, request, timeout: float):
        name = f"/{node.strip('/')}/{service}"
        client = self._clients.get((name, service))
        if client is None:
            client = self._clients[(name, service)] = self.node.create_client(srv_type, name)
        if not client.wait_for_service(timeout_sec=timeout):
            raise ParamError(f"{name}: no such service (is /{node.strip('/')} running?)")
        future = client.call_async(request)
        self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done() or future.result() is None:
            raise ParamError(f"{name}: no answer within {timeout} s")
        return future.result()

    def set(self, node: str, name: str, value: Any, timeout: float = 5.0) -> SetParametersResult:
        """Set one parameter; the node's SetParametersResult (successful, reason)."""
        req = SetParameters.Request()
        req.parameters = [Parameter(name, value=_ros_value(value)).to_parameter_msg()]
        return self._call(SetParameters, node, "set_parameters", req, timeout).results[0]

    def get(self, node: str, name: str, timeout: float = 5.0) -> Any:
        """One parameter's value, as Python (lists for arrays)."""
        req = GetParameters.Request(names=[name])
        values = self._call(GetParameters, node, "get_parameters", req, timeout).values
        if not values or values[0].type == 0:
            raise ParamError(f"/{node.strip('/')}: parameter {name} is not set")
        v = parameter_value_to_python(values[0])
        return list(v) if not isinstance(v, str | bytes | bool | int | float) else v


    def describe(self, node: str, name: str, timeout: float = 5.0) -> ParameterDescriptor:
        """One parameter's descriptor (description, constraints, read-only), as `ros2 param
        describe` shows it."""
        req = DescribeParameters.Request(names=[name])
        out = self._call(DescribeParameters, node, "describe_parameters", req, timeout)
        if not out.descriptors:
            raise ParamError(f"/{node.strip('/')}: parameter {name} is not declared")
        return out.descriptors[0]


def _ros_value(value: Any) -> Any:
    """A list of numbers with an int among floats becomes all floats (one ROS array type)."""
    if isinstance(value, list | tuple):
        if any(isinstance(v, float) for v in value) and all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            return [float(v) for v in value]
        return list(value)
    return value


def set_parameter(node: str, name: str, value: Any, timeout: float = 5.0,
                  domain_id: int | None = None) -> SetParametersResult:
    with ParamClient(domain_id) as c:
        return c.set(node, name, value, timeout)


def get_parameter(node: str, name: str, timeout: float = 5.0,
                  domain_id: int | None = None) -> Any:
    with ParamClient(domain_id) as c:
        return c.get(node, name, timeout)
