"""Full ROS 2 message definitions ("ros2msg" schemas), as rosbag2 writes them into MCAP.

An MCAP file is self-describing: each channel's schema carries the complete
text needed to decode its CDR bytes without any ROS installation. For ROS 2
that text is the type's `.msg` file followed by every type it depends on,
each dependency once, each introduced by a separator line of 80 `=` and a
`MSG: pkg/Type` line. This module builds exactly that, the way
rosbag2_storage_mcap's message definition cache does:

- the `.msg` files are found through the ament index, at
  `<prefix>/share/<pkg>/msg/<Type>.msg` (the ROS 2 PyPI wheels install them
  under the venv prefix, which `tools/with_env` puts on AMENT_PREFIX_PATH);
- dependencies are the non-primitive field types of each text (unqualified
  names belong to the text's own package), appended depth first in sorted
  order, each the first time it is met.

If a `.msg` file cannot be found, the definition is reconstructed from the
Python message class's introspection (its SLOT_TYPES). That text has the
fields with their exact types but neither comments nor constants nor default
values (the Python class does not keep the constants' declared types), and it
starts with a comment line saying so. Readers decode the data the same way.
"""
import importlib
import re
from functools import lru_cache
from pathlib import Path

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

SEPARATOR = '=' * 80

PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring',
})

# 'pkg/Type' or 'pkg/msg/Type'
TYPE_NAME = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/(?:msg/)?([a-zA-Z][a-zA-Z0-9_]*)$')
# The type of a field line: 'std_msgs/Header' in 'std_msgs/Header header', 'Point' in 'Point[] points'.
# Same expression as rosbag2_storage_mcap, so both find the same dependencies.
FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')

FALLBACK_NOTE = ('# reconstructed from the Python message class: no .msg file was found; '
                 'comments, constants and defaults are not available')

# rosidl (IDL) basic type names -> .msg names
_IDL_TO_MSG = {
    'boolean': 'bool', 'octet': 'byte', 'float': 'float32', 'double': 'float64',
    'char': 'char', 'wchar': 'wchar',
}


def split_type_name(type_name: str):
    """'sensor_msgs/msg/Image' or 'sensor_msgs/Image' -> ('sensor_msgs', 'Image'); ValueError otherwise."""
    match = TYPE_NAME.match(type_name)
    if not match:
        raise ValueError(f"message type name '{type_name}' is not of the form pkg/msg/Type")
    return match.group(1), match.group(2)


def message_class(type_name: str):
    """'sensor_msgs/msg/Image' (or 'pkg/Type', or a service's or action's message such as
    'pkg/srv/Name_Event') -> the generated Python class; ValueError for a malformed name,
    ImportError or AttributeError when the type is not installed."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts.insert(1, 'msg')
    if len(parts) != 3 or not all(part.isidentifier() for part in parts):
        raise ValueError(f"message type name '{type_name}' is not of the form pkg/msg/Type")
    package, interface, name = parts
    return getattr(importlib.import_module(f'{package}.{interface}'), name)


def find_msg_file(package: str, type_name: str):
    """Path of <share>/<package>/msg/<type_name>.msg through the ament index, or None."""
    try:
        share = get_package_share_directory(package)
    except (PackageNotFoundError, ValueError):
        return None
    path = Path(share) / 'msg' / f'{type_name}.msg'
    return path if path.is_file() else None


def parse_dependencies(text: str, package: str):
    """The set of 'pkg/Type' names that the field lines of a .msg text refer to."""
    dependencies = set()
    for match in FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in PRIMITIVE_TYPES:
            continue
        dependencies.add(field_type if '/' in field_type else f'{package}/{field_type}')
    return dependencies


def _msg_name_of(slot_type) -> str:
    """The .msg spelling of a rosidl_parser type object (a SLOT_TYPES entry)."""
    from rosidl_parser import definition as idl

    if isinstance(slot_type, idl.BasicType):
        return _IDL_TO_MSG.get(slot_type.typename, slot_type.typename)
    if isinstance(slot_type, idl.NamespacedType):
        return f'{slot_type.namespaces[0]}/{slot_type.name}'
    if isinstance(slot_type, idl.BoundedString):
        return f'string<={slot_type.maximum_size}'
    if isinstance(slot_type, idl.UnboundedString):
        return 'string'
    if isinstance(slot_type, idl.BoundedWString):
        return f'wstring<={slot_type.maximum_size}'
    if isinstance(slot_type, idl.UnboundedWString):
        return 'wstring'
    if isinstance(slot_type, idl.Array):
        return f'{_msg_name_of(slot_type.value_type)}[{slot_type.size}]'
    if isinstance(slot_type, idl.BoundedSequence):
        return f'{_msg_name_of(slot_type.value_type)}[<={slot_type.maximum_size}]'
    if isinstance(slot_type, idl.UnboundedSequence):
        return f'{_msg_name_of(slot_type.value_type)}[]'
    raise ValueError(f'unsupported field type {slot_type!r}')


def reconstruct_msg_text(package: str, type_name: str) -> str:
    """A .msg text (fields only) built from the generated Python class `package.msg.type_name`."""
    try:
        module = importlib.import_module(f'{package}.msg')
        message_class = getattr(module, type_name)
    except (ImportError, AttributeError) as error:
        raise LookupError(f"no .msg file and no Python class for '{package}/msg/{type_name}': {error}") from error
    field_names = message_class.get_fields_and_field_types().keys()
    lines = [FALLBACK_NOTE]
    for field_name, slot_type in zip(field_names, message_class.SLOT_TYPES):
        lines.append(f'{_msg_name_of(slot_type)} {field_name}')
    return '\n'.join(lines) + '\n'


@lru_cache(maxsize=None)
def msg_text(type_name: str) -> str:
    """The .msg text of one type ('pkg/Type' or 'pkg/msg/Type'), from its file or reconstructed."""
    package, name = split_type_name(type_name)
    path = find_msg_file(package, name)
    if path is not None:
        return path.read_text()
    return reconstruct_msg_text(package, name)


@lru_cache(maxsize=None)
def full_definition(type_name: str) -> str:
    """The ros2msg schema text of `type_name`: its .msg text, then each dependency once.

    Raises ValueError for a malformed type name and LookupError for a type that
    has neither a .msg file nor a Python class.
    """
    seen = set()

    def append_recursive(name: str, depth: int) -> str:
        if depth <= 0:
            raise LookupError(f'message definition of {type_name} nests too deeply (a cycle?)')
        package, _ = split_type_name(name)
        text = msg_text(name)
        result = text
        for dependency in sorted(parse_dependencies(text, package)):
            if dependency in seen:
                continue
            seen.add(dependency)
            result += f'\n{SEPARATOR}\nMSG: {dependency}\n' + append_recursive(dependency, depth - 1)
        return result

    return append_recursive(type_name, 50)
