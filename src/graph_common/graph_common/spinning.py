"""Spinning a node's callbacks in a background thread.

Nodes that run a loop of their own (the simulator stepping physics) keep
their main thread for it and let a background thread serve the callbacks.
"""
import threading

from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor


class BackgroundSpinner:
    """Serve `node`'s callbacks on a daemon thread until `stop()` or context shutdown."""

    def __init__(self, node):
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)
        self.thread = threading.Thread(target=self._spin, name=f'{node.get_name()}_spin', daemon=True)
        self.thread.start()

    def _spin(self):
        try:
            self.executor.spin()
        except ExternalShutdownException:
            pass  # Ctrl-C: rclpy shut the context down, nothing more to serve.

    def stop(self):
        self.executor.shutdown()
        self.thread.join(timeout=2.0)


def run_node(make_node, args=None, spin=None, config_errors=(ValueError,), on_exit=None) -> int:
    """The `main()` of a node: init, build it, spin until Ctrl-C or shutdown, clean up; the exit code.

    make_node: the Node class (or any callable returning the node).
    spin: how to serve it, `spin(node)`; default rclpy.spin.
    config_errors: exceptions that mean a bad parameter or device at start: logged (they name the
        problem) and exit code 1 instead of a traceback.
    on_exit: called with the node after spinning ends, before it is destroyed (e.g. a summary).
    """
    import rclpy

    rclpy.init(args=args)
    node, exit_code = None, 0
    try:
        node = make_node()
        (spin or rclpy.spin)(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except config_errors as error:
        name = getattr(make_node, '__name__', 'node')
        rclpy.logging.get_logger(node.get_name() if node is not None else name).error(str(error))
        exit_code = 1
    finally:
        if node is not None:
            if on_exit is not None:
                on_exit(node)
            node.destroy_node()
        rclpy.try_shutdown()
    return exit_code
