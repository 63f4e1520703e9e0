"""Write or check the files generated from the nodes' parameter classes (smog_common.params):
the installed YAML configs of smog_bringup and the parameter tables of docs/nodes.md.

    python tools/gen_params.py [--write]     (make params)
"""
from smog_bringup.preflight import PARAMS as SPECS  # the nodes' parameter classes
from smog_common.params import entries


def _resolve(ref: str):
    import importlib
    module, cls = ref.split(':')
    return getattr(importlib.import_module(module), cls)


def _yaml_value(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, str):
        return '""' if v == '' else v
    if isinstance(v, tuple):
        return '[' + ', '.join(_yaml_value(x) for x in v) + ']'
    return repr(v)


def config_yaml(package: str, node: str) -> str:
    """The installed parameters file of a node: every parameter at its default."""
    spec = _resolve(SPECS[(package, node)])
    # The assimilator is one node of that name; the per-drone nodes live in /drone_<i>.
    key = node if node == 'assimilator' else '/**'
    lines = [f'# Parameters of the {node} node ({package}), generated from {spec.__module__}.'
             f'{spec.__name__}', '# by `make params`: edit the class, '
             'not this file.', f'{key}:', '  ros__parameters:']
    rows = [(f'    {n}: {_yaml_value(d)}', doc) for n, d, doc in entries(spec)]
    width = max(len(r) for r, _ in rows) + 2
    lines += [f'{r:<{width}}# {doc}' if doc else r for r, doc in rows]
    return '\n'.join(lines) + '\n'


def markdown_table(package: str, node: str) -> str:
    spec = _resolve(SPECS[(package, node)])
    rows = ['| parameter | default | meaning |', '|---|---|---|']
    rows += [f'| `{n}` | {_yaml_value(d)} | {doc} |' for n, d, doc in entries(spec)]
    return '\n'.join(rows) + '\n'


def generated_files(root) -> dict:
    """{path: content} of every generated file (configs, and docs/nodes.md's tables)."""
    import pathlib
    import re
    root = pathlib.Path(root)
    out = {root / 'smog_bringup' / 'config' / f'{node}.yaml': config_yaml(pkg, node)
           for pkg, node in SPECS}
    docs = root / 'docs' / 'nodes.md'
    text = docs.read_text()
    for pkg, node in SPECS:
        begin, end = f'<!-- params {node} -->\n', f'<!-- /params {node} -->'
        pattern = re.escape(begin) + r'.*?' + re.escape(end)
        if not re.search(pattern, text, flags=re.S):
            raise ValueError(f'{docs}: no "{begin.strip()}" ... "{end}" block')
        block = begin + markdown_table(pkg, node) + end
        text = re.sub(pattern, lambda _, block=block: block, text, flags=re.S)
    out[docs] = text
    return out


def main(argv=None) -> int:
    import argparse
    p = argparse.ArgumentParser(description='Write or check the files generated from the '
                                'nodes\' parameter classes.')
    p.add_argument('--root', default='.', help='the repository root')
    p.add_argument('--write', action='store_true', help='write them (default: check only)')
    args = p.parse_args(argv)
    stale = []
    for path, content in generated_files(args.root).items():
        if not path.exists() or path.read_text() != content:
            stale.append(path)
            if args.write:
                path.write_text(content)
    for path in stale:
        print(f"{'wrote' if args.write else 'stale'}: {path}")
    return 1 if stale and not args.write else 0


if __name__ == '__main__':
    raise SystemExit(main())
