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
