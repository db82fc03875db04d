#pragma once
// Option and result structs bound as Python classes, pycolmap style: the C++ field
// names as attributes (read-write), defaults from the C++ default constructor, a
// keyword constructor that refuses unknown names, a readable __repr__, todict(),
// equality, copy and pickling.  Fields are declared once, through field().
#include <pybind11/pybind11.h>

#include <memory>
#include <string>
#include <type_traits>
#include <vector>

#include "bindings.hpp"

template <class T>
class StructBinding {
 public:
  StructBinding(py::handle scope, const char* name, const char* doc)
      : cls_(scope, name, doc),
        names_(std::make_shared<std::vector<std::string>>()),
        float32_(std::make_shared<std::vector<bool>>()),
        name_(name) {}

  template <class M>
  StructBinding& field(const char* name, M T::*member, const char* doc) {
    cls_.def_readwrite(name, member, doc);
    names_->push_back(name);
    float32_->push_back(std::is_same<M, float>::value);
    return *this;
  }

  py::class_<T>& cls() { return cls_; }

  /// The constructor, __repr__, todict, __eq__, copy and pickling over the fields.
  py::class_<T>& finish() {
    auto names = names_;
    const std::string type = name_;
    auto set_fields = [names, type](py::object self, const py::dict& kw) {
      for (auto item : kw) {
        const std::string key = py::str(item.first);
        bool known = false;
        for (const auto& n : *names) known = known || n == key;
        if (!known) {
          std::string all;
          for (const auto& n : *names) all += (all.empty() ? "" : ", ") + n;
          throw py::type_error(type + " has no field '" + key + "' (fields: " + all + ")");
        }
        self.attr(key.c_str()) = item.second;
      }
    };
    auto todict = [names](py::object self) {
      py::dict d;
      for (const auto& n : *names) {
        py::object v = self.attr(n.c_str());
        d[n.c_str()] = py::hasattr(v, "todict") ? v.attr("todict")() : v;
      }
      return d;
    };
    cls_.def(py::init([]() { return T{}; }), "Defaults of the C++ struct.")
        .def(py::init([set_fields](py::kwargs kw) {
               py::object o = py::cast(T{});
               set_fields(o, kw);
               return o.cast<T>();
             }),
             "Defaults of the C++ struct, with the given fields replaced (unknown names: TypeError).")
        .def("todict", todict, "The fields as a dict (nested options as dicts).")
        .def("__repr__",
             [names, float32 = float32_, type](py::object self) {
               std::string s = type + "(";
               for (std::size_t i = 0; i < names->size(); ++i) {
                 py::object v = self.attr((*names)[i].c_str());
                 if (py::isinstance<py::array>(v)) v = v.attr("tolist")();
                 // a float32 field shows its shortest float32 text (0.95, not 0.949999988)
                 const std::string text = (*float32)[i]
                                              ? std::string(py::str(py::module_::import("numpy").attr("float32")(v)))
                                              : std::string(py::repr(v));
                 s += (i ? ", " : "") + (*names)[i] + "=" + text;
               }
               return s + ")";
             })
        .def("__eq__",
             [todict](py::object a, py::object b) {
               if (!py::isinstance(b, py::type::of(a))) return false;
               py::object eq = py::module_::import("numpy").attr("array_equal");
               py::dict da = todict(a), db = todict(b);
               for (auto item : da)
                 if (!eq(item.second, db[item.first]).cast<bool>()) return false;
               return true;
             })
        .def("__copy__", [](const T& self) { return T(self); })
        .def("__deepcopy__", [](const T& self, py::dict) { return T(self); }, py::arg("memo"))
        .def(py::pickle(
            [names](py::object self) {
              py::dict d;
              for (const auto& n : *names) d[n.c_str()] = self.attr(n.c_str());
              return d;
            },
            [set_fields](const py::dict& d) {
              py::object o = py::cast(T{});
              set_fields(o, d);
              return o.cast<T>();
            }));
    cls_.attr("__hash__") = py::none();
    return cls_;
  }

 private:
  py::class_<T> cls_;
  std::shared_ptr<std::vector<std::string>> names_;
  std::shared_ptr<std::vector<bool>> float32_;
  std::string name_;
};
