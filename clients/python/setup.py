"""Compiles the gRPC stubs from the repository's proto into the built package, so that nothing
generated is kept in git and the client always matches the server it ships with."""

import pathlib
import shutil
import tempfile

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = pathlib.Path(__file__).resolve().parent
PROTO = HERE.parent.parent / "proto" / "focusreg" / "v1" / "registration.proto"


class BuildWithStubs(build_py):
    """The usual build, plus focusreg_client/_gen/registration_pb2{,_grpc}.py from the proto."""

    def run(self):
        super().run()
        from grpc_tools import protoc  # a build requirement (pyproject.toml)

        if not PROTO.exists():
            raise SystemExit(f"focusreg-client: {PROTO} not found: install from the focusreg repository")
        with tempfile.TemporaryDirectory() as tmp:
            root = pathlib.Path(tmp)
            # Compiled under the package's path, so that the stubs import each other as
            # focusreg_client._gen.registration_pb2.
            staged = root / "focusreg_client" / "_gen" / "registration.proto"
            staged.parent.mkdir(parents=True)
            shutil.copyfile(PROTO, staged)
            include = pathlib.Path(protoc.__file__).parent / "_proto"
            args = ["protoc", f"-I{root}", f"-I{include}", f"--python_out={root}", f"--grpc_python_out={root}",
                    f"--pyi_out={root}", str(staged.relative_to(root))]
            if protoc.main(args) != 0:
                raise SystemExit(f"focusreg-client: protoc failed on {PROTO}")
            staged.unlink()
            (staged.parent / "__init__.py").write_text('"""Stubs generated from proto/focusreg/v1/registration.proto."""\n')
            out = pathlib.Path(self.build_lib) / "focusreg_client" / "_gen"
            shutil.rmtree(out, ignore_errors=True)
            shutil.copytree(staged.parent, out)


setup(cmdclass={"build_py": BuildWithStubs})
